"""Soma (polycube) blocks as Drake models, generated from `Piece` definitions.

A block's body frame is the block frame B of `soma_drake.core.poses`: the cube of
piece cell c occupies unit * [c, c + 1]. Each unit cube is one collision box (so
contact sees the true polycube, not its hull) and one visual box in the piece's
colour. Mass and inertia are those of solid wood (paper §3: 25 mm wooden blocks).

Public API, kept stable for perception and planning:
  * `block_sdf(piece, unit=DEFAULT_UNIT) -> str` — an SDFormat model of one block;
  * `add_block(plant, piece, ...) -> ModelInstanceIndex`;
  * `add_blocks(plant, blocks, X_WT=..., ...) -> list[ModelInstanceIndex]` — blocks
    at given X_TB poses (from `soma_drake.core.poses.block_pose`), free or welded;
  * `block_body(plant, instance)`.
"""

from __future__ import annotations

import logging
from typing import Iterable, Mapping, Sequence

import numpy as np
from pydrake.math import RigidTransform
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import ModelInstanceIndex

from soma_drake.core.pieces import DEFAULT_UNIT, Piece
from soma_drake.errors import PieceError
from soma_drake.models.sdf import WOOD, ContactMaterial, as_transform, inertia_text, pose_text, rgba_text

log = logging.getLogger(__name__)

#: Density of the wooden blocks, kg/m^3 (beech/maple ~ 650-750).
WOOD_DENSITY = 700.0

#: Clearance (m) of a block's collision cubes on each side face (the visual cubes are full
#: size): two blocks side by side on the unit grid have 2 * SIDE_CLEARANCE between them. The
#: side faces are those parallel to the block's `up_axis` (block-frame axis; default z_B);
#: along it the cubes keep (almost) the full unit, so that a block resting on the face
#: normal to up_axis sits at its nominal height. A block resting on a side face sits
#: SIDE_CLEARANCE low (and what stands on it another SIDE_CLEARANCE): give each block the
#: axis that is vertical where it will rest (`vertical_axis`).
SIDE_CLEARANCE = 0.0007

#: Name of a block's single body inside its model instance.
BODY_NAME = "block"


def block_model_name(piece: Piece, index: int | None = None, prefix: str = "block") -> str:
    """Model instance name of a block: 'block_V', or 'block_V_2' for a second copy."""
    return f"{prefix}_{piece.name}" if index is None else f"{prefix}_{piece.name}_{index}"


def block_mass_properties(piece: Piece, unit: float = DEFAULT_UNIT,
                          density: float = WOOD_DENSITY) -> tuple[float, np.ndarray, np.ndarray]:
    """(mass kg, p_BBcm, I_BBcm_B 3x3) of a solid block made of the piece's unit cubes."""
    m_cube = density * unit ** 3
    centres = (piece.cells_array + 0.5) * unit
    mass = m_cube * len(centres)
    p_com = centres.mean(axis=0)
    I = np.zeros((3, 3))
    for c in centres:
        d = c - p_com
        I += np.eye(3) * (m_cube * unit * unit / 6.0) + m_cube * (d @ d * np.eye(3) - np.outer(d, d))
    return mass, p_com, I


def vertical_axis(X_WB) -> int:
    """The block-frame axis (0, 1, 2 for x_B, y_B, z_B) nearest the world's vertical in
    pose X_WB (4x4 or RigidTransform)."""
    R = as_transform(X_WB).rotation().matrix()
    return int(np.argmax(np.abs(R[2, :])))


def collision_boxes(cells) -> list[tuple[np.ndarray, np.ndarray]]:
    """The block's cells as a few axis-aligned boxes [lo, hi) of whole cells (greedy: from
    each free cell in order, grow along x, then y, then z while the new slab is all free
    cells of the block), e.g. 2 boxes for V, L, T, Z and A, 3 for B and P."""
    free = {tuple(int(v) for v in c) for c in cells}
    boxes = []
    for cell in sorted(free):
        if cell not in free:
            continue
        lo, hi = np.array(cell), np.array(cell) + 1
        for axis in range(3):
            while True:
                ranges = [range(lo[k], hi[k]) if k != axis else (hi[k],) for k in range(3)]
                slab = [(x, y, z) for x in ranges[0] for y in ranges[1] for z in ranges[2]]
                if not all(c in free for c in slab):
                    break
                hi[axis] += 1
        free -= {(x, y, z) for x in range(lo[0], hi[0]) for y in range(lo[1], hi[1]) for z in range(lo[2], hi[2])}
        boxes.append((lo, hi))
    return boxes


def block_sdf(piece: Piece, unit: float = DEFAULT_UNIT, *, density: float = WOOD_DENSITY,
              color: Sequence[float] | None = None, material: ContactMaterial = WOOD,
              model_name: str | None = None, static: bool = False, up_axis: int = 2) -> str:
    """SDFormat text of one block: body `block`, frame B, one visual box per unit cube and a
    few collision boxes (`collision_boxes`).

    `color` defaults to `piece.color`; `static` makes a fixed model (e.g. a target
    shape mock-up or a perception fixture); `up_axis` is the block-frame axis the
    collision boxes keep their height along (SIDE_CLEARANCE on the four faces parallel to it).
    """
    if up_axis not in (0, 1, 2):
        raise PieceError(f"block {piece.name!r}: up_axis must be 0, 1 or 2 (x_B, y_B, z_B), got {up_axis!r}")
    if not unit > 0:
        raise PieceError(f"block {piece.name!r}: unit must be positive, got {unit!r}")
    if not density > 0:
        raise PieceError(f"block {piece.name!r}: density must be positive, got {density!r}")
    name = model_name or block_model_name(piece)
    rgba = rgba_text(piece.color if color is None else color)
    mass, p_com, I = block_mass_properties(piece, unit, density)
    # Collision boxes are a hair lower than the unit, so that stacked cubes do not start in
    # penetration, and SIDE_CLEARANCE narrower on each vertical side: the blocks' manufacturing
    # clearance, without which a block lowered between neighbours exactly one unit apart
    # scrapes and pushes them (a real assembly needs the same slack). Runs of cubes share one
    # box (`collision_boxes`): no unphysical grooves between a block's own cubes, and fewer
    # contact surfaces for the physics (the built cube steps ~20 % faster than one box per cube).
    elements = []
    for i, (lo, hi) in enumerate(collision_boxes(piece.cells)):
        n = hi - lo
        size = n * unit - 2 * SIDE_CLEARANCE
        size[up_axis] = n[up_axis] * unit - 0.002 * unit
        pose = pose_text(p=(lo + hi) / 2 * unit)
        elements.append(
            f"<collision name='box_{i}'><pose>{pose}</pose>"
            f"<geometry><box><size>{size[0]:.9g} {size[1]:.9g} {size[2]:.9g}</size></box></geometry>"
            f"{material.proximity_text()}</collision>")
    for i, cell in enumerate(piece.cells):
        pose = pose_text(p=(np.asarray(cell, dtype=float) + 0.5) * unit)
        elements.append(
            f"<visual name='cube_{i}'><pose>{pose}</pose>"
            f"<geometry><box><size>{unit:.9g} {unit:.9g} {unit:.9g}</size></box></geometry>"
            f"<material><diffuse>{rgba}</diffuse></material></visual>")
    return (
        "<?xml version='1.0'?>\n"
        "<sdf version='1.9' xmlns:drake='http://drake.mit.edu'>"
        f"<model name='{name}'>"
        f"<static>{'true' if static else 'false'}</static>"
        f"<link name='{BODY_NAME}'>"
        f"<inertial><pose>{pose_text(p=p_com)}</pose><mass>{mass:.9g}</mass>"
        f"<inertia>{inertia_text(I)}</inertia></inertial>"
        + "".join(elements) +
        "</link></model></sdf>\n")


def add_block(plant: MultibodyPlant, piece: Piece, *, unit: float = DEFAULT_UNIT,
              model_name: str | None = None, **sdf_options) -> ModelInstanceIndex:
    """Adds one (free) block to `plant` (before Finalize) and returns its model instance."""
    text = block_sdf(piece, unit, model_name=model_name, **sdf_options)
    (instance,) = Parser(plant).AddModelsFromString(text, "sdf")
    return instance


def add_blocks(plant: MultibodyPlant, blocks: Iterable[tuple[Piece, object]], *,
               X_WT=None, unit: float = DEFAULT_UNIT, fixed: bool = False,
               name_prefix: str = "block", up_axes: Mapping[str, int] | None = None,
               **sdf_options) -> list[ModelInstanceIndex]:
    """Adds blocks at poses X_TB (4x4 or RigidTransform) on a table whose frame is X_WT.

    Free blocks get X_WB = X_WT X_TB as their default pose (before Finalize);
    `fixed=True` welds them to the world there instead. Repeated pieces get numbered
    model names (block_V, block_V_2, ...; `name_prefix` replaces "block").
    `up_axes` {model name: axis} gives blocks their collision `up_axis` (default z_B).
    """
    X_WT = RigidTransform() if X_WT is None else as_transform(X_WT)
    counts: dict[str, int] = {}
    instances = []
    for piece, X_TB in blocks:
        counts[piece.name] = counts.get(piece.name, 0) + 1
        n = counts[piece.name]
        name = block_model_name(piece, None if n == 1 else n, name_prefix)
        options = dict(sdf_options)
        if up_axes and name in up_axes:
            options["up_axis"] = int(up_axes[name])
        instance = add_block(plant, piece, unit=unit, model_name=name, **options)
        X_WB = X_WT @ as_transform(X_TB)
        body = plant.GetBodyByName(BODY_NAME, instance)
        if fixed:
            plant.WeldFrames(plant.world_frame(), body.body_frame(), X_WB)
        else:
            plant.SetDefaultFloatingBaseBodyPose(body, X_WB)
        instances.append(instance)
    log.debug("added %d blocks", len(instances))
    return instances


def block_body(plant: MultibodyPlant, instance: ModelInstanceIndex):
    """The single rigid body (frame B) of a block model instance."""
    return plant.GetBodyByName(BODY_NAME, instance)
