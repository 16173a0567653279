"""The planning core: pieces, rotations, shapes and the assembly solver.

Plain Python and NumPy only -- no Drake import -- so it is fast to import and test.
"""
