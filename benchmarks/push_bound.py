#!/usr/bin/env python
"""How large a push the gait can catch at all: the linear-inverted-pendulum bounds behind
``enac-jax walk --push-sweep``.

    python benchmarks/push_bound.py [--config walk] [--set K=V ...] [--impulse 2.0] [--out F.json]

For the push of the sweep (0.1 s on the trunk, centred in the single support of the window's
third step: ``enac_jax.studies.walk.push_window``) and each direction (forward, outward toward
the stance foot's outer side, inward toward the swing foot), from the config's reference gait,
the model's mass, ω = √(g / gait.com_height) and the stance sole's CoP box
(``controller.dcm.cop_limit`` of the sensing points' extent):

* ``room_mm``: how far the CoP can move beyond the planned ZMP in that direction at the push;
* ``ankle_ns``: the largest impulse the stance ankle alone absorbs, m ω room
  (:func:`enac_jax.biped.stabiliser.capture_offset`);
* ``t_land_s``: when the next support on that side lands in the plan (forward and inward: the
  swing foot; outward: the stance foot itself, after the other foot's step);
* ``offset_mm``: how far beyond its plan that support must land to catch ``--impulse``;
  ``offset_if_landing_now_mm`` the same if it could land as early as the swing foot does (for
  outward: a crossing step or an instant side step, neither of which the gait has).

The pendulum takes the push as an impulse and the CoP at the room's edge at once, so these are
optimistic bounds: a measured sweep survives less.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

DIRECTIONS = ("forward", "outward", "inward")


def bounds(cfg, impulse: float) -> dict:
    from enac_jax.biped.episode import Episode
    from enac_jax.biped.stabiliser import G, capture_offset
    from enac_jax.studies.walk import PUSH_DURATION, PUSH_STEP, push_window

    ep = Episode(cfg)
    ref, spec = ep.ref, ep.spec
    start, stance = push_window(ep, PUSH_STEP)
    k = int(round((start + PUSH_DURATION / 2) / ref.dt))
    swing = 1 - stance
    contact = np.asarray(ref.contact, bool)

    def landing(foot: int, after: int) -> int:
        """The first sample after ``after`` at which ``foot`` touches down again."""
        c = contact[after:, foot]
        lifted = np.flatnonzero(~c)
        if not len(lifted):
            raise ValueError("the window ends before the foot lifts")
        down = np.flatnonzero(c[lifted[0]:])
        if not len(down):
            raise ValueError("the window ends before the foot lands: use more gait.window_steps")
        return after + lifted[0] + down[0]

    mass = float(np.sum(ep.mj_model.body_mass))
    omega = float(np.sqrt(G / cfg.gait.com_height))
    off = np.asarray(spec.sole_offsets)[:, :2]
    lo, hi = off.min(axis=0), off.max(axis=0)
    mid, half = (lo + hi) / 2, (hi - lo) / 2 * cfg.controller.dcm.cop_limit
    corners = np.array([[mid[0] + sx * half[0], mid[1] + sy * half[1]]
                        for sx in (-1, 1) for sy in (-1, 1)])
    zmp_in_sole = np.asarray(ref.zmp_plan[k]) - np.asarray(ref.feet[k, stance, :2])
    out_y = -1.0 if stance == 0 else 1.0
    units = {"forward": (1.0, 0.0), "outward": (0.0, out_y), "inward": (0.0, -out_y)}
    t_swing = (landing(swing, k) - k) * ref.dt
    t_stance = (landing(stance, k) - k) * ref.dt
    rows = {}
    for name in DIRECTIONS:
        u = np.asarray(units[name])
        room = float(np.max(corners @ u) - zmp_in_sole @ u)
        t_land = t_stance if name == "outward" else t_swing
        rows[name] = dict(
            room_mm=round(room * 1e3, 1), ankle_ns=round(mass * omega * room, 2),
            t_land_s=round(t_land, 3),
            offset_mm=round(float(capture_offset(impulse, mass, omega, room, t_land)) * 1e3, 1),
            offset_if_landing_now_mm=round(
                float(capture_offset(impulse, mass, omega, room, t_swing)) * 1e3, 1))
    return dict(impulse_ns=impulse, mass_kg=round(mass, 3), omega=round(omega, 3),
                dcm_shift_mm=round(impulse / (mass * omega) * 1e3, 1),
                cop_limit=cfg.controller.dcm.cop_limit, push_centre_s=round(k * ref.dt, 3),
                stance=stance, directions=rows)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--config", default="walk")
    ap.add_argument("--set", dest="overrides", action="append", default=[], metavar="K=V")
    ap.add_argument("--impulse", type=float, default=2.0, help="N·s (default 2)")
    ap.add_argument("--out", type=Path)
    a = ap.parse_args(argv)
    if not a.impulse > 0:
        print("push_bound.py: error: --impulse: must be > 0", file=sys.stderr)
        return 2
    from enac_jax.config import ConfigError, load
    try:
        # enough steps after the push for the stance foot's next landing
        cfg = load(a.config, ["gait.window_steps=6", "gait.n_steps=11"] + a.overrides)
        res = dict(config=a.config, overrides=a.overrides, **bounds(cfg, a.impulse))
    except (ConfigError, ValueError) as e:
        print(f"push_bound.py: error: {e}", file=sys.stderr)
        return 2
    print(f"| direction | room [mm] | ankle alone [N·s] | next support lands [s] | "
          f"offset for {a.impulse:g} N·s [mm] | the same, landing with the swing foot [mm] |")
    print("|---|---:|---:|---:|---:|---:|")
    for name, r in res["directions"].items():
        print(f"| {name} | {r['room_mm']} | {r['ankle_ns']} | {r['t_land_s']} | {r['offset_mm']} | "
              f"{r['offset_if_landing_now_mm']} |")
    print(json.dumps({k: v for k, v in res.items() if k != "directions"}))
    if a.out:
        a.out.parent.mkdir(parents=True, exist_ok=True)
        a.out.write_text(json.dumps(res, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
