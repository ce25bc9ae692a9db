"""CTC alone on MEXONE: each controller form, exact model vs the default mismatch + deviations.

Usage: python benchmarks/ctc_table.py [--config quick] [--forms hybrid,...] [--set k=v ...]
                                      [--out benchmarks/ctc_table.json]
"""
import argparse
import json
import sys
import time

import jax


def main(argv=None):
    from enac_jax import config
    from enac_jax.run.evaluate import ctc_summary
    ap = argparse.ArgumentParser()
    ap.add_argument("--config", default="quick")
    ap.add_argument("--forms", default="hybrid,projected,paper")
    ap.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--out", default=None)
    a = ap.parse_args(argv)
    exact = ["model_error.mass_rel=0", "model_error.com_rel=0", "model_error.inertia_rel=0",
             "init.joint_dev=0", "init.vel_dev=0"]
    rows = []
    for form in a.forms.split(","):
        for name, ov in (("exact, no deviation", exact), ("default mismatch + deviations", [])):
            cfg = config.load(a.config, a.overrides + ov + [f"controller.form={form}"])
            t = time.time()
            s, _, _ = ctc_summary(cfg)
            s.update(form=form, setting=name, seconds=round(time.time() - t, 1))
            rows.append(s)
            print(json.dumps(s), file=sys.stderr)
    keys = ["form", "setting", "fell", "zmp_rms_x_mm", "zmp_rms_y_mm", "zmp_max_x_mm",
            "zmp_inside_fraction", "joint_pos_rms_rad", "joint_vel_rms_rad_s"]
    print("| " + " | ".join(keys) + " |")
    print("|" + "---|" * len(keys))
    for r in rows:
        print("| " + " | ".join(f"{r[k]:.3g}" if isinstance(r[k], float) else str(r[k]) for k in keys) + " |")
    if a.out:
        with open(a.out, "w") as fh:
            json.dump({"device": str(jax.devices()[0]), "config": a.config, "overrides": a.overrides,
                       "rows": rows}, fh, indent=1)


if __name__ == "__main__":
    main()
