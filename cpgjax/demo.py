"""`cpgjax demo`: the small CPU demo (a minute or two on a laptop).

1. The oscillator alone (`oscillator_figures`): the Fig. 4 entrainment of the pair and the pi/2
   phase of the quad element, as PNG figures plus the measured period, amplitude, entrainment
   frequency and phase lag (explicit Euler at 1 ms).
2. A tiny learning sweep on the robot (`sweeps/demo.toml`: 3 lanes, short trials) into OUT/sweep,
   on the backend `cpgjax sweep` would choose (cpgjax/backend.py: native on a CPU), and its report
   (OUT/sweep/report.md with Table 1 beside the paper's, Figs 9-10).
   Rerunning resumes (or, once complete, only rewrites the report). `--no-sweep` skips it.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from analysis import table1
from cpgjax import backend, oscillator as osc, sweep
from cpgjax.paths import data_path

DT = 1e-3  # s, integration step of the demo (Euler at 1 ms within 0.1 %: docs/design-notes.md, 'Matsuoka oscillator')
T_RUN = 18.0  # s, long enough for Fig. 4 (input from 4.1 s to 14.1 s) and a free run to settle
TRANSIENT = 8.0  # s discarded before measuring free-running quantities
FORCE_START, FORCE_DURATION, FORCE_FREQ, FORCE_AMP = 4.1, 10.0, 0.4, 0.4  # Fig. 4 caption


DEMO_SWEEP = data_path("sweeps", "demo.toml")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", type=Path, default=Path("runs/demo"), help="directory for figures and numbers")
    parser.add_argument("--no-sweep", action="store_true", help="only the oscillator figures")


def upward_crossings(x: np.ndarray, dt: float) -> np.ndarray:
    """Linearly interpolated times of the upward zero crossings of x, where x[i] is at (i + 1) dt."""
    i = np.nonzero((x[:-1] < 0) & (x[1:] >= 0))[0]
    return (i + 1 + x[i] / (x[i] - x[i + 1])) * dt


def _simulate(name: str, a1: np.ndarray) -> np.ndarray:
    """q (T, 6) of the named parameter set driven by a1 (T,) through eq 13 (a5 = 0)."""
    params = osc.matsuoka_params(name)
    a = osc.feedback_vector(jnp.asarray(a1, jnp.float32), 0.0)
    _, q = jax.jit(osc.rollout)(params, osc.init_state(), a, DT)
    return np.asarray(q, np.float64)


def oscillator_figures(out_dir: Path) -> dict:
    """Run the oscillator experiments, write fig4_entrainment.png and quad_phase.png to out_dir
    and return the measured numbers (s, Hz, rad)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    n = int(round(T_RUN / DT))
    t = (np.arange(n) + 1) * DT  # time of q[i]
    t_in = np.arange(n) * DT  # a[i] acts over [t_in[i], t_in[i] + DT)
    on = (t_in >= FORCE_START) & (t_in < FORCE_START + FORCE_DURATION)
    a1 = np.where(on, FORCE_AMP * np.sin(2 * np.pi * FORCE_FREQ * (t_in - FORCE_START)), 0.0)
    settled = t > TRANSIENT
    nums: dict = {}

    # free-running pair and quad element, both parameter sets
    free = {name: _simulate(name, np.zeros(n)) for name in ("walking", "fig4")}
    for name, q in free.items():
        y = q[:, 0] - q[:, 1]
        up = upward_crossings(y, DT)
        period = float(np.diff(up[up > TRANSIENT]).mean())
        up34 = upward_crossings(q[:, 2] - q[:, 3], DT)
        up56 = upward_crossings(q[:, 4] - q[:, 5], DT)
        up34 = up34[up34 > TRANSIENT]
        quad_period = float(np.diff(up34).mean())
        lag = np.mean([up56[up56 > s][0] - s for s in up34[:-1]]) * 2 * np.pi / quad_period
        nums[name] = {
            "pair_period_s": period,
            "pair_period_formula_s": float(2 * np.pi / osc.natural_frequency(osc.matsuoka_params(name))),
            "pair_amplitude": float(0.5 * np.ptp(y[settled])),
            "quad_period_s": quad_period,
            "quad_lag_rad": float(lag),  # > 0: (q5 - q6) lags (q3 - q4)
        }

    # Fig. 4: entrainment of the fig4 pair by a 0.4 Hz, 0.4-amplitude sinusoid
    q = _simulate("fig4", a1)
    y = q[:, 0] - q[:, 1]
    up = upward_crossings(y, DT)
    locked = up[(up > FORCE_START + 4.0) & (up < FORCE_START + FORCE_DURATION)]
    phase = np.angle(np.exp(1j * 2 * np.pi * FORCE_FREQ * (locked - FORCE_START)))
    nums["fig4_entrained"] = {
        "output_frequency_hz": float(1.0 / np.diff(locked).mean()),
        "input_frequency_hz": FORCE_FREQ,
        # input phase at the output's upward zero crossings (rad, in (-pi, pi]) and its spread
        "input_phase_at_output_upcrossing_rad": float(np.angle(np.mean(np.exp(1j * phase)))),
        "phase_spread_rad": float(np.ptp(np.unwrap(phase))),
        "amplitude": float(0.5 * np.ptp(y[(t > FORCE_START + 4.0) & (t < FORCE_START + FORCE_DURATION)])),
    }

    fig, ax = plt.subplots(figsize=(9, 3.2))
    ax.plot(t_in, a1, "--", color="tab:gray", label="$a_1$ (input)")
    ax.plot(t, y, color="tab:blue", label="$q_1 - q_2$ (output)")
    ax.axvspan(FORCE_START, FORCE_START + FORCE_DURATION, color="tab:orange", alpha=0.08)
    ax.set(
        xlabel="time (s)",
        ylabel="signal (dimensionless)",
        xlim=(0, T_RUN),
        title=(
            f"Fig. 4: entrainment (tau={osc.PARAM_SETS['fig4'][0]}, tau'={osc.PARAM_SETS['fig4'][1]}, "
            f"c={osc.PARAM_SETS['fig4'][2]}); free {1 / nums['fig4']['pair_period_s']:.3f} Hz, "
            f"locked {nums['fig4_entrained']['output_frequency_hz']:.4f} Hz"
        ),
    )
    ax.legend(loc="lower left", ncol=2, fontsize=8, framealpha=0.9)
    fig.tight_layout()
    fig.savefig(out_dir / "fig4_entrainment.png", dpi=120)
    plt.close(fig)

    qw = free["walking"]
    d34, d56 = qw[:, 2] - qw[:, 3], qw[:, 4] - qw[:, 5]
    show = (t > TRANSIENT) & (t < TRANSIENT + 3 * nums["walking"]["quad_period_s"])
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 3.4), gridspec_kw={"width_ratios": [2.2, 1]})
    ax1.plot(t[show], d34[show], label="$q_3 - q_4$")
    ax1.plot(t[show], d56[show], label="$q_5 - q_6$")
    ax1.set(
        xlabel="time (s)",
        ylabel="output (dimensionless)",
        title=f"quad element, walking set, free-running: $q_5-q_6$ lags by "
        f"{nums['walking']['quad_lag_rad'] / np.pi:.3f} $\\pi$",
    )
    ax1.legend(loc="upper left", bbox_to_anchor=(1.0, 1.0), fontsize=8)
    ax2.plot(d34[settled], d56[settled], color="tab:purple")
    ax2.set(xlabel="$q_3 - q_4$ (dimensionless)", ylabel="$q_5 - q_6$ (dimensionless)", aspect="equal")
    ax2.set_title("phase portrait\n(runs anticlockwise: $q_5-q_6$ lags)", fontsize=9)
    fig.tight_layout()
    fig.savefig(out_dir / "quad_phase.png", dpi=120)
    plt.close(fig)

    (out_dir / "oscillator.json").write_text(json.dumps(nums, indent=2) + "\n")
    return nums


def run(args: argparse.Namespace) -> int:
    nums = oscillator_figures(args.out)
    for name in ("walking", "fig4"):
        m = nums[name]
        print(
            f"{name:8s} pair: period {m['pair_period_s']:.4f} s (Matsuoka 2011 formula "
            f"{m['pair_period_formula_s']:.4f} s), amplitude of q1-q2 {m['pair_amplitude']:.3f}; "
            f"quad: period {m['quad_period_s']:.4f} s, (q5-q6) lags (q3-q4) by "
            f"{m['quad_lag_rad']:.3f} rad = {m['quad_lag_rad'] / np.pi:.3f} pi"
        )
    e = nums["fig4_entrained"]
    print(
        f"Fig. 4 entrainment: output {e['output_frequency_hz']:.4f} Hz for a {e['input_frequency_hz']} Hz input, "
        f"input phase at output up-crossing {e['input_phase_at_output_upcrossing_rad']:.3f} rad "
        f"(spread {e['phase_spread_rad']:.4f} rad), amplitude {e['amplitude']:.3f}"
    )
    print(f"figures and numbers in {args.out}/")
    if args.no_sweep:
        return 0
    sw = sweep.load(DEMO_SWEEP)
    r = backend.run_sweep(sw, args.out / "sweep")  # the engine `cpgjax sweep` would pick; it says which
    print(f"demo sweep: {r.trials} trials in {r.wall_s:.0f} s (compile {r.compile_s:.0f} s)")
    print(f"report: {table1.write_report(args.out / 'sweep')}")
    return 0
