"""Action filters, apart from planning: what the policy's action may not do, given the grid.

Both act on the normalised action (surge in [-0.2, 1], yaw in [-1, 1]) of N vehicles at once.

* Reverse guard. The ten sonars cover +-100 deg of the bow; astern the vehicle is blind. A
  surge < 0 is passed on only when the strip `reverse_guard_m` behind the safety shell's stern,
  the shell's width, is in the grid, seen, and not believed occupied. Otherwise the surge is 0
  and the policy's yaw stands (it turns on the spot).
* Drift hazard (aware of the current). With no thrust along the heading, the vehicle goes where
  the current carries it: p(t) = p + v_c t. When that path, over `drift_horizon_s`, takes the
  shell (bow, centre or stern) into a cell believed occupied or outside the fence, a command that
  would let it drift (surge at or under the current's own push along the heading) is a hazard:
  the surge is raised to hold station along the heading against the current, u = -v_c . e_psi
  (contract.velocity_to_action), astern only where the reverse guard allows it. The current's
  cross component cannot be met by surge, so the hold is given only where it removes the hazard:
  where the cross component alone (p + v_x t, v_x = v_c - (v_c . e_psi) e_psi) also reaches the
  wall, only a turn helps, which is the policy's (and the planner's), and the command stands
  (taking the policy's surge away there left it without steerage and measured worse: SITL
  multi-target under 0.5 m/s abeam, docs/navigation.md "Current"). The policy's yaw stands.

The current (north, east, m/s) is not measured here: onboard it is the controller's estimate
(controller/current_estimate.py, handed over each tick by Autonomy.set_current), in `mapless
eval` the scenario's own.
"""
from __future__ import annotations

import math

import numpy as np

from mapless.controller.contract import ACTION_LOW, velocity_to_action
from mapless.controller.navigation.config import SafetyConfig

STERN_M = 1.1  # the safety shell's stern behind the vehicle's centre (plant: 0.73 - 0.105 + 0.5 m)
BOW_M = 1.1  # and its bow ahead of it (the shell is symmetric about the centre to a few cm)
ABEAM_M = (-0.6, 0.0, 0.6)  # samples across the shell's 1 m width (plus a margin)


def _cells_bad(grids, costs_fence, lanes, pn, pe, need_seen: bool) -> np.ndarray:
    """Per lane: any of the points (L, K) lies off the grid, in a cell believed occupied, outside
    the fence, or (need_seen) in water never seen."""
    h, w = grids.shape
    c = grids.cfg.cell_m
    o = grids.origin[lanes]
    i = np.floor((pn - o[:, 0:1]) / c).astype(np.int64)
    j = np.floor((pe - o[:, 1:2]) / c).astype(np.int64)
    off = (i < 0) | (i >= h) | (j < 0) | (j >= w)
    ii, jj = np.clip(i, 0, h - 1), np.clip(j, 0, w - 1)
    ll = np.broadcast_to(np.asarray(lanes)[:, None], ii.shape)
    seen = grids.seen[ll, ii, jj]
    bad = off | (seen & (grids.logodds[ll, ii, jj] > 0.0)) | costs_fence[ll, ii, jj]
    if need_seen:
        bad |= ~seen
    return bad.any(axis=1)


def stern_clear(grids, fence_cells, lanes, north, east, psi, cfg: SafetyConfig) -> np.ndarray:
    """Per lane: the strip behind the stern is seen and free (reversing is allowed)."""
    d = STERN_M + np.arange(0.0, cfg.reverse_guard_m + 1e-9, 0.5)
    across = np.asarray(ABEAM_M)
    c, s = np.cos(psi)[:, None, None], np.sin(psi)[:, None, None]
    pn = north[:, None, None] - d[None, :, None] * c - across[None, None, :] * s
    pe = east[:, None, None] - d[None, :, None] * s + across[None, None, :] * c
    return ~_cells_bad(grids, fence_cells, lanes, pn.reshape(len(lanes), -1), pe.reshape(len(lanes), -1), True)


def drift_hazard(grids, fence_cells, lanes, north, east, psi, current, cfg: SafetyConfig) -> np.ndarray:
    """Per lane: drifting with the current for drift_horizon_s takes the shell onto a remembered wall."""
    cur = np.broadcast_to(np.asarray(current, dtype=np.float64), (len(lanes), 2))
    if cfg.drift_horizon_s <= 0:
        return np.zeros(len(lanes), dtype=bool)
    t = np.arange(0.5, cfg.drift_horizon_s + 1e-9, 0.5)
    along = np.array([-STERN_M, 0.0, BOW_M])
    c, s = np.cos(psi)[:, None, None], np.sin(psi)[:, None, None]
    pn = north[:, None, None] + cur[:, 0, None, None] * t[None, :, None] + along[None, None, :] * c
    pe = east[:, None, None] + cur[:, 1, None, None] * t[None, :, None] + along[None, None, :] * s
    moving = np.hypot(cur[:, 0], cur[:, 1]) > 1e-6
    return moving & _cells_bad(grids, fence_cells, lanes, pn.reshape(len(lanes), -1), pe.reshape(len(lanes), -1), False)


def filter_actions(action, grids, fence_cells, lanes, north, east, psi, current, cfg: SafetyConfig):
    """The filtered actions (L, 2) and, per lane, which filter acted: 0 none, 1 reverse guard, 2 drift hazard."""
    a = np.array(action, dtype=np.float64).reshape(-1, 2)
    lanes = np.atleast_1d(np.asarray(lanes, dtype=np.int64))
    north, east, psi = (np.atleast_1d(np.asarray(x, dtype=np.float64)) for x in (north, east, psi))
    acted = np.zeros(len(lanes), dtype=np.int8)
    clear = stern_clear(grids, fence_cells, lanes, north, east, psi, cfg) if cfg.reverse_guard_m > 0 else np.ones(len(lanes), bool)
    block = (a[:, 0] < 0) & ~clear
    a[block, 0] = 0.0
    acted[block] = 1
    hazard = drift_hazard(grids, fence_cells, lanes, north, east, psi, current, cfg)
    cur = np.broadcast_to(np.asarray(current, dtype=np.float64), (len(lanes), 2))
    if hazard.any():
        # the hold meets only the current along the heading: where its cross component alone
        # still sets the shell onto the wall, holding along the heading does not help
        k = np.flatnonzero(hazard)
        e = np.stack([np.cos(psi[k]), np.sin(psi[k])], axis=1)
        cross = cur[k] - np.sum(cur[k] * e, axis=1, keepdims=True) * e
        hazard[k] &= ~drift_hazard(grids, fence_cells, lanes[k], north[k], east[k], psi[k], cross, cfg)
    for k in np.flatnonzero(hazard):
        # hold station along the heading: speed through the water that cancels the current's push
        hold = -(cur[k, 0] * math.cos(psi[k]) + cur[k, 1] * math.sin(psi[k]))
        s_hold, _ = velocity_to_action(hold, 0.0)
        if hold > 0 and a[k, 0] < s_hold:
            a[k, 0], acted[k] = s_hold, 2
        elif hold < 0 and a[k, 0] > s_hold and clear[k]:
            a[k, 0], acted[k] = max(s_hold, float(ACTION_LOW[0])), 2
    return a, acted
