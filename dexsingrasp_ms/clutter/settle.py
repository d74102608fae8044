"""Settle check of clutter layouts in SAPIEN (the only clutter module that needs the simulator).

A layout passes when, dropped in its rest pose on the table with no hand and simulated for
``steps`` physics steps (timestep ``1 / SIM_FREQ``), every object stays within ``max_drift``
(3D distance) of its start. Overlapping or unsupported objects get pushed apart and fail.

Many layouts share one CPU PhysX scene: each sits on its own table, ``spacing`` metres apart, so
they cannot touch. The physics constants come from ``dexsingrasp_ms.scene_config``; the global SAPIEN
defaults changed for the check are restored afterwards.
"""

from __future__ import annotations

import contextlib

import numpy as np

from .. import scene_config as sc
from .specs import MAX_OBJECTS, TYPE_HALF_SIZES


@contextlib.contextmanager
def _physx_defaults(physx):
    saved = (physx.get_default_material(), physx.get_shape_config(), physx.get_body_config(),
             physx.get_scene_config())
    mat = saved[0]
    mat_vals = (mat.static_friction, mat.dynamic_friction, mat.restitution)
    try:
        physx.set_default_material(static_friction=sc.FRICTION, dynamic_friction=sc.FRICTION, restitution=0.0)
        physx.set_shape_config(contact_offset=sc.CONTACT_OFFSET, rest_offset=sc.REST_OFFSET)
        # SAPIEN 3.0.3 keeps the solver iterations in the body config (set_scene_config has none)
        physx.set_body_config(solver_position_iterations=sc.SOLVER_POSITION_ITERATIONS,
                              solver_velocity_iterations=sc.SOLVER_VELOCITY_ITERATIONS)
        physx.set_scene_config(enable_tgs=True)
        yield
    finally:
        physx.set_default_material(*mat_vals)
        physx.set_shape_config(saved[1])
        physx.set_body_config(saved[2])
        physx.set_scene_config(saved[3])


def _yaw_quat(yaw):
    return [float(np.cos(yaw / 2)), 0.0, 0.0, float(np.sin(yaw / 2))]  # wxyz


def _settle_batch(arrays, steps, substeps, spacing):
    import sapien

    physx = sapien.physx
    with _physx_defaults(physx):
        scene = sapien.Scene([physx.PhysxCpuSystem()])
        scene.set_timestep(1.0 / sc.SIM_FREQ)
        material = physx.PhysxMaterial(sc.FRICTION, sc.FRICTION, 0.0)
        n = len(arrays)
        cols = int(np.ceil(np.sqrt(n)))
        tx, ty, tz = (0.5 * v for v in sc.TABLE_SIZE)
        bodies, starts, owner = [], [], []
        for i, arr in enumerate(arrays):
            ox, oy = spacing * (i % cols), spacing * (i // cols)
            b = scene.create_actor_builder()
            b.add_box_collision(half_size=(tx, ty, tz), material=material)
            b.set_initial_pose(sapien.Pose([ox, oy, sc.TABLE_HEIGHT - tz]))
            b.build_static(name=f"table_{i}")
            for j, (x, y, yaw, typ) in enumerate(arr):
                if typ < 0:
                    continue
                half = TYPE_HALF_SIZES[int(round(typ))]
                b = scene.create_actor_builder()
                density = sc.PIECE_DENSITY[int(round(typ))]
                b.add_box_collision(half_size=tuple(half), material=material, density=density)
                p = [ox + float(x), oy + float(y), sc.TABLE_HEIGHT + float(half[2])]
                b.set_initial_pose(sapien.Pose(p, _yaw_quat(float(yaw))))
                e = b.build(name=f"obj_{i}_{j}")
                bodies.append(e)
                starts.append(p)
                owner.append(i)
        for _ in range(steps * substeps):
            scene.step()
        end = np.array([e.pose.p for e in bodies], dtype=np.float64)
        drift = np.linalg.norm(end - np.array(starts), axis=1)
        worst = np.zeros(n)
        np.maximum.at(worst, np.array(owner), drift)
        return worst


def settle_drift(arrays, steps: int = 40, substeps: int = 1, batch_size: int = 64,
                 spacing: float = 1.5) -> np.ndarray:
    """(N,) largest 3D displacement of any object of each layout after the simulation."""
    arrays = np.asarray(arrays, dtype=np.float64)
    if arrays.ndim == 2:
        arrays = arrays[None]
    if arrays.ndim != 3 or arrays.shape[2] != 4 or arrays.shape[1] > MAX_OBJECTS:
        raise ValueError(f"expected (N, <=9, 4) layout arrays, got {arrays.shape}")
    if spacing < max(sc.TABLE_SIZE[:2]) + 0.1:
        raise ValueError("spacing must keep the tables apart")
    out = np.zeros(len(arrays))
    for s in range(0, len(arrays), batch_size):
        out[s:s + batch_size] = _settle_batch(arrays[s:s + batch_size], steps, substeps, spacing)
    return out


def settle_check(arrays, steps: int = 40, max_drift: float = 0.005, substeps: int = 1,
                 batch_size: int = 64) -> np.ndarray:
    """(N,) bool: which layouts (``(N, 9, 4)`` rows ``[x, y, yaw, type]``, type -1 = padding) keep
    every object within ``max_drift`` metres of its start over ``steps * substeps`` physics steps."""
    return settle_drift(arrays, steps=steps, substeps=substeps, batch_size=batch_size) <= max_drift


__all__ = ["settle_check", "settle_drift"]
