"""Write the hand-set reference policy mu(x) = k * roll rate as a `cpgjax-policy` file: the initial
policy of sweeps/proxy_online.toml until a policy learned in simulation replaces it.

    python sweeps/policies/make_reference.py                   # sweeps/policies/reference_k2.npz
    python sweeps/policies/make_reference.py --k 2.4 --out sweeps/policies/reference_k2.4.npz

The weights are cpgjax.evaluate.reference_policy's (the shape the learned policies take, paper
Fig. 10; reports/evaluations.md: k = 2 walks 3 m on the default hardware proxy):

- w_mu: least-squares fit of mu(x) = k * roll rate (rad/s -> dimensionless) on the paper's 15 x 15
  NGnet over [-2, 2]^2 rad/s (`evaluate.fit_roll_gain_weights`);
- w_c = 0: no critic (the paper's online learning started from a simulation-learned critic too;
  with this file the critic starts from zero);
- w_sigma = 0: sigma = 0.5 (eq 33), learner.init's guess.

The file's parameter sets are the model's defaults (robot.env_params(), reward_params(),
trial_params(), startup_params(), learner rate_scale 0.1 as in the sweep files); a sweep's
init_policy uses only the weights and checks the NGnet layout. The fit is deterministic, the
file's created_utc is not: the sweep's identity hashes the weights, not the file.
A policy learned in simulation replaces it with
`cpgjax export RUN_DIR --lane N --latest --out FILE` and `cpgjax sweep ... --set sweep.init_policy="FILE"`.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent


def write_reference(path, k: float = 2.0) -> Path:
    """Write the reference policy with gain k (s/rad) to `path` (cpgjax/policy.py format)."""
    from cpgjax import evaluate, export, learner, reward, robot, startup, trial

    pol = evaluate.reference_policy(k)
    lp = trial.LaneParams(
        env=robot.env_params(),
        learner=learner.kimura_params(rate_scale=0.1),
        reward=reward.reward_params(),
        startup=startup.startup_params(),
        trial=trial.trial_params(),
        net=pol.net,
    )
    w = trial.PolicyWeights(w_mu=pol.w_mu, w_c=np.zeros_like(pol.w_mu), w_sigma=np.float32(0.0))
    return export.export_policy(
        path,
        w,
        lp,
        {"reference_k": float(k), "fit_rms": pol.meta["fit_rms"], "made_by": "sweeps/policies/make_reference.py"},
    )


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--k", type=float, default=2.0, help="gain of mu = k * roll rate, s/rad (default 2)")
    ap.add_argument("--out", type=Path, default=HERE / "reference_k2.npz")
    args = ap.parse_args(argv)
    path = write_reference(args.out, args.k)
    print(f"wrote {path} (reference policy, k = {args.k:g})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
