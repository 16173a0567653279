"""LeafSystems and small Diagrams that glue the layers (see DESIGN.md, "The loop"): the motion
controller (`controller`), the planner state machine of the closed loop (`planner_system`, with
`move_motions` timing and checking one move at a time), and the wrist perception it triggers
(`triggered_perception`). The loop itself is wired in `soma_drake.closed_loop`."""
