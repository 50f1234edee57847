"""The twin's camera in numbers: calibration error and the detected object's 3-D error, against ground truth.

    python benchmarks/braccio_camera.py [--resets 30] [--seed 0]

For each depth-noise level (σ at 1 m: 0, 2 mm — an OAK-D-like stereo camera at this range — and
5 mm) and with / without moving the detection back to the object's centre: ``T_base_cam`` from one
view of the table's ChArUco board against the simulator's camera pose (mm, degrees), then the
detected target's distance from the object's true centre over ``--resets`` resets of
``twin:braccio`` (mean, p90, max, in mm; the thesis reports ~9.45 mm on the real arm). Prints JSON.
"""

from __future__ import annotations

import argparse
import json
import os

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402

from robozoo.envs import make_env  # noqa: E402
from robozoo.hardware.calibration import pose_error  # noqa: E402


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--resets", type=int, default=30)
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    results = {}
    for noise in (0.0, 0.002, 0.005):
        for centre in (True, False):
            env = make_env("twin:braccio", depth_noise=noise, centre=centre)
            env.set_seed(args.seed)
            mm, deg = pose_error(env.T_base_cam, env.camera.T_world_cam)
            for _ in range(args.resets):
                env.reset()
            e = 1000 * np.array(env.detection_errors)
            results[f"noise_{noise * 1000:g}mm{'' if centre else '_surface'}"] = {
                "calibration_mm": round(mm, 2), "calibration_deg": round(deg, 3),
                "detection_mm_mean": round(float(e.mean()), 2), "detection_mm_p90": round(float(np.percentile(e, 90)), 2),
                "detection_mm_max": round(float(e.max()), 2), "resets": args.resets}
            env.close()
    print(json.dumps(results, indent=1))
    return results


if __name__ == "__main__":
    main()
