"""Claims: the README's headline numbers, asserted from fresh runs of the CLI.

    python benchmarks/claims.py [--out DIR]

Runs ``cdl-cosim run`` (the paper, by co-simulation) and the same with ``--loop interpreted`` (twice each, alternately),
``cdl-cosim run --engine monolithic`` and ``cdl-cosim run ablation``, and the paper and the ablation again with
the native FMUs (``--flavour native``), each in its own process with the built-in defaults, then checks:

* learning: tracking RMS < 0.015 m for every vehicle and weight spread < 0.01 (the paper's claims);
* experience: tracking RMS < 0.015 m for every vehicle;
* co-simulation within 10 % of the monolithic engine (tracking RMS of both phases, W_bar);
* ablation: experience without the NN >= 10x, with non-cooperative weights >= 5x the cooperative RMS;
* the compiled stepping loop: the paper run with the native FMUs takes at most 2x the monolithic engine's wall
  time, and with the Python FMUs at most 0.6x the interpreted loop's (``--loop interpreted``); the compiled
  loop's series and weights are the interpreted loop's bit for bit (every run's own ``wall_time_s``, measured
  in this invocation);
* the native flavour gives the Python flavour's results: tracking RMS and W_bar within 1e-9 relative on the
  paper run and the ablation, the ablation ratios equal to three digits;
* model exchange (``--flavour native --interface-type me``: the master integrates the FMUs with one RK4) is the
  monolithic engine built from FMUs: tracking RMS and W_bar within 1e-9 relative of ``--engine monolithic`` on
  the paper run and the ablation, the ablation ratios equal to three digits. Its wall time against the
  monolithic engine's is printed, not asserted (README, *Speed*);
* FMI 3.0 (``--fmi-version 3``) gives the FMI 2.0 FMUs' paper run, series and weights bit for bit, by co-simulation
  and by model exchange;
* checkpointing changes nothing: the native paper run and ablation with ``--checkpoint-every 20`` (13 checkpoints
  in the paper, one at every phase's end) give the same series and weights bit for bit as without.

Prints one line per claim with its value and exits 1 if any fails (``.ci/run`` runs it after the
tests). About 4 minutes on this project's 2-core machine.
"""
import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))


def run(*args) -> dict:
    t0 = time.perf_counter()
    r = subprocess.run([sys.executable, "-m", "orchestrator", "run", *map(str, args), "--quiet", "--no-figures"],
                       capture_output=True, text=True, cwd=REPO)
    if r.returncode != 0:
        raise SystemExit(f"claims: cdl-cosim run {' '.join(map(str, args))} failed ({r.returncode}): "
                         f"{r.stderr[-2000:]}")
    out = Path(args[args.index("--out") + 1])
    print(f"  ran {' '.join(map(str, args))} in {time.perf_counter() - t0:.0f} s", flush=True)
    return json.loads((out / "metrics.json").read_text())


def rel_gap(ma: dict, mb: dict, a: Path, b: Path) -> float:
    """The worst relative difference of two runs' tracking RMS (every phase) and W_bar (every vehicle)."""
    import numpy as np

    gaps = []
    for phase in [k for k in ma if isinstance(ma[k], dict) and "tracking_rms" in ma[k]]:
        x, y = np.array(ma[phase]["tracking_rms"]), np.array(mb[phase]["tracking_rms"])
        gaps.append(np.max(np.abs(x - y) / np.abs(y)))
    for f in sorted(a.glob("weights*.npz")):
        with np.load(f) as wa, np.load(b / f.name) as wb:
            x, y = wa["W_bar"], wb["W_bar"]
            gaps.append(np.max(np.abs(x - y)) / np.max(np.abs(y)))
    return float(max(gaps))


def same_run(a: Path, b: Path) -> bool:
    """Whether two runs recorded the same series (CSV bytes) and weights (bit for bit)."""
    import numpy as np

    if any((a / f).read_bytes() != (b / f).read_bytes() for f in ("learning.csv", "experience.csv")):
        return False
    with np.load(a / "weights.npz") as x, np.load(b / "weights.npz") as y:
        return all(np.array_equal(x[k], y[k]) for k in ("W_bar", "W_final"))


def same_files(a: Path, b: Path) -> bool:
    """Whether two runs wrote the same series (every CSV, bytes) and weights (every weights file, bit for bit)."""
    import numpy as np

    names = sorted(p.name for p in a.iterdir() if p.suffix in (".csv", ".npz"))
    if names != sorted(p.name for p in b.iterdir() if p.suffix in (".csv", ".npz")):
        return False
    for name in names:
        if name.endswith(".csv") and (a / name).read_bytes() != (b / name).read_bytes():
            return False
        if name.endswith(".npz"):
            with np.load(a / name) as x, np.load(b / name) as y:
                if not all(np.array_equal(x[k], y[k]) for k in x.files):
                    return False
    return True


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=None, help="keep the runs here (default: a temporary folder)")
    args = ap.parse_args()
    from orchestrator.compare import compare_runs

    with tempfile.TemporaryDirectory(prefix="cdl_claims_") as tmp:
        base = args.out or Path(tmp)
        cosim, mono, abl = base / "paper", base / "paper-mono", base / "ablation"
        print("claims: fresh runs", flush=True)
        # the two loops twice each, alternately: the fastest of each, so that a slow spell of a shared machine
        # (single runs vary by up to 30 % here) cannot decide the ratio
        mc = run("paper", "--out", cosim)
        mcp = run("paper", "--loop", "interpreted", "--out", base / "paper-interpreted-loop")
        mc2 = run("paper", "--out", base / "paper-again")
        mcp2 = run("paper", "--loop", "interpreted", "--out", base / "paper-interpreted-loop-again")
        wall_compiled = min(mc["wall_time_s"], mc2["wall_time_s"])
        wall_python = min(mcp["wall_time_s"], mcp2["wall_time_s"])
        mm = run("paper", "--engine", "monolithic", "--out", mono)
        ma = run("ablation", "--out", abl)
        mcn = run("paper", "--flavour", "native", "--out", base / "paper-native")
        man = run("ablation", "--flavour", "native", "--out", base / "ablation-native")
        me = ("--flavour", "native", "--interface-type", "me")
        mme = run("paper", *me, "--out", base / "paper-me")
        mame = run("ablation", *me, "--out", base / "ablation-me")
        mamo = run("ablation", "--engine", "monolithic", "--out", base / "ablation-mono")
        run("paper", "--flavour", "native", "--fmi-version", "3", "--out", base / "paper-fmi3")
        run("paper", *me, "--fmi-version", "3", "--out", base / "paper-me-fmi3")
        same_fmi3 = same_run(base / "paper-native", base / "paper-fmi3") and \
            same_run(base / "paper-me", base / "paper-me-fmi3")
        every = ("--flavour", "native", "--checkpoint-every", "20")
        run("paper", *every, "--out", base / "paper-checkpointed")
        run("ablation", *every, "--out", base / "ablation-checkpointed")
        same_checkpointed = same_files(base / "paper-native", base / "paper-checkpointed") and \
            same_files(base / "ablation-native", base / "ablation-checkpointed")
        me_gap = max(rel_gap(mme, mm, base / "paper-me", mono), rel_gap(mame, mamo, base / "ablation-me",
                                                                           base / "ablation-mono"))
        me_digits = all(f"{mame['ablation'][k]:.3g}" == f"{mamo['ablation'][k]:.3g}" for k in mamo["ablation"]
                        if isinstance(mamo["ablation"][k], float))
        flavour_gap = max(rel_gap(mc, mcn, cosim, base / "paper-native"),
                          rel_gap(ma, man, abl, base / "ablation-native"))
        ratio_digits = all(f"{ma['ablation'][k]:.3g}" == f"{man['ablation'][k]:.3g}" for k in ma["ablation"]
                           if isinstance(ma["ablation"][k], float))
        same_loop = same_run(cosim, base / "paper-interpreted-loop") and same_run(cosim, base / "paper-again")
        d = compare_runs(cosim, mono)
        lt, et = max(mc["learning"]["tracking_rms"]), max(mc["experience"]["tracking_rms"])
        spread = max(mc["learning"]["weight_spread"]) if isinstance(mc["learning"]["weight_spread"], list) \
            else mc["learning"]["weight_spread"]
        gap_track = max(max(d["learning.tracking_rms_rel_diff"]), max(d["experience.tracking_rms_rel_diff"]))
        gap_w = max(d["W_bar_rel_l2_diff"])
        a = ma["ablation"]
        claims = [
            ("learning tracking RMS, worst vehicle [m]", lt, "<", 0.015),
            ("weight spread at the end of learning", spread, "<", 0.01),
            ("experience tracking RMS, worst vehicle [m]", et, "<", 0.015),
            ("co-simulation vs monolithic, tracking RMS, worst relative gap", gap_track, "<", 0.10),
            ("co-simulation vs monolithic, W_bar relative L2, worst vehicle", gap_w, "<", 0.10),
            ("ablation: no NN / cooperative", a["no_nn_over_cooperative"], ">=", 10.0),
            ("ablation: non-cooperative / cooperative", a["noncooperative_over_cooperative"], ">=", 5.0),
            ("monolithic run complete", float(mm["complete"]), ">=", 1.0),
            ("native FMUs in the compiled loop / monolithic engine, wall time of the paper run",
             mcn["wall_time_s"] / mm["wall_time_s"], "<=", 2.0),
            ("Python FMUs: compiled loop / interpreted loop, wall time of the paper run (fastest of two each)",
             wall_compiled / wall_python, "<=", 0.6),
            ("compiled loop vs interpreted loop: series, W_bar and W_final bit for bit", float(same_loop), ">=", 1.0),
            ("native vs python flavour, tracking RMS and W_bar, worst relative gap", flavour_gap, "<=", 1e-9),
            ("native vs python flavour, ablation ratios equal to three digits", float(ratio_digits), ">=", 1.0),
            ("model exchange vs monolithic, tracking RMS and W_bar, worst relative gap", me_gap, "<=", 1e-9),
            ("model exchange vs monolithic, ablation ratios equal to three digits", float(me_digits), ">=", 1.0),
            ("FMI 3.0 vs FMI 2.0, paper run by co-simulation and by model exchange, bit for bit", float(same_fmi3),
             ">=", 1.0),
            ("checkpointing on vs off, native paper run and ablation, series and weights bit for bit",
             float(same_checkpointed), ">=", 1.0),
        ]
        print(f"  paper wall time: python FMUs {mc['wall_time_s']:.1f} and {mc2['wall_time_s']:.1f} s "
              f"(interpreted loop {mcp['wall_time_s']:.1f} and {mcp2['wall_time_s']:.1f} s), "
              f"native {mcn['wall_time_s']:.1f} s, monolithic engine {mm['wall_time_s']:.1f} s; model exchange "
              f"{mme['wall_time_s']:.1f} s ({mme['wall_time_s'] / mm['wall_time_s']:.2f}x the monolithic engine)")
        failed = 0
        for name, value, op, limit in claims:
            ok = value < limit if op == "<" else value <= limit if op == "<=" else value >= limit
            failed += not ok
            print(f"{'PASS' if ok else 'FAIL'}  {name}: {value:.4g} (claim {op} {limit:g})")
        verdict = f"all {len(claims)} hold" if not failed else f"{failed} of {len(claims)} do not hold"
        print(f"claims: {verdict}")
        return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
