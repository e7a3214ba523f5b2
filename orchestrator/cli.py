"""``cdl-cosim``: build and validate the FMUs, run scenarios. The only place that talks to the user.

Exit codes: 0 success, 1 a run failed mid-way (outputs kept, marked incomplete),
2 bad input (one line on stderr, nothing run), 130/143 interrupted by SIGINT/SIGTERM.
"""
from __future__ import annotations

import argparse
import re
import sys
from pathlib import Path
from typing import List, Optional

from cdl_fmu.slaves import FLAVOURS

from . import checks
from .fmi_master.execution import FORMER_LOOP_NAMES, LOOPS
from .series import FORMATS as SERIES_FORMATS

__all__ = ["main"]

EXIT_BAD_INPUT = 2


def _flag(check, parse=checks.from_text):
    """An argparse type: the shared check of a flag's text (orchestrator.checks), its words after the flag's name."""
    def convert(text: str):
        try:
            return parse(check, text)
        except checks.BadValue as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None
    convert.__name__ = check.__name__
    return convert


_positive_float = _flag(checks.positive)
_nonneg_float = _flag(checks.nonnegative)
_positive_int = _flag(checks.count, checks.integer_from_text)


def _loop(text: str) -> str:
    """--loop: a loop's name, or its former name (checked against the choices after this)."""
    return FORMER_LOOP_NAMES.get(text, text)


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit 2 (argparse's own convention)
        self.exit(EXIT_BAD_INPUT, f"cdl-cosim: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="cdl-cosim", description="Cooperative deterministic learning control of UGV fleets as FMI "
                                              "components: FMI 2.0 and 3.0 FMUs, co-simulation and model exchange, "
                                              "run by an fmpy-based master.")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)

    b = sub.add_parser("build", help="build the FMUs")
    b.set_defaults(execute=_cmd_build)
    b.add_argument("--out", type=Path, default=Path("fmus"), help="output folder (default: fmus/)")
    b.add_argument("--flavour", choices=FLAVOURS, default="python",
                   help="python (default): PythonFMU slaves; native: the equations compiled from C, no Python")
    b.add_argument("--fmi-version", type=int, choices=(2, 3), default=2,
                   help="2 (default): FMI 2.0; 3: FMI 3.0, with arrays and an aarch64-linux binary (native only)")

    v = sub.add_parser("validate", help="check FMUs with fmpy, and SSP archives against the standard's schemas "
                       "(zero problems expected)")
    v.set_defaults(execute=_cmd_validate)
    v.add_argument("fmus", nargs="*", type=Path,
                   help="FMU or .ssp files (default: fmus/*.fmu); an SSP 2.0 file's arrays checked against its FMUs")
    v.add_argument("--flavour", choices=FLAVOURS,
                   help="with no FMU given: validate the built-in FMUs of this flavour (built if needed)")
    v.add_argument("--fmi-version", type=int, choices=(2, 3),
                   help="with no FMU given: of this FMI version (3: native; built if needed)")

    e = sub.add_parser("export-controller", help="build a trained controller FMU from a weights file")
    e.set_defaults(execute=_cmd_export_controller)
    e.add_argument("--weights", type=Path, required=True, metavar="FILE", help="weights.npz of a learning run")
    e.add_argument("--vehicle", type=_positive_int, required=True, metavar="I", help="vehicle (1-based)")
    e.add_argument("--out", type=Path, required=True, metavar="FILE.fmu")
    e.add_argument("--flavour", choices=FLAVOURS, default="python", help="python (default) or native")
    e.add_argument("--fmi-version", type=int, choices=(2, 3), default=2, help="2 (default) or 3 (native only)")

    x = sub.add_parser("export-ssp", help="export a phase of a scenario as an SSP archive (1.0 for FMI 2.0 FMUs, "
                       "2.0 for FMI 3.0)")
    x.set_defaults(execute=_cmd_export_ssp)
    x.add_argument("scenario", nargs="?", default="paper", help="built-in name or TOML file (default: paper)")
    x.add_argument("--out", type=Path, required=True, metavar="FILE.ssp")
    x.add_argument("--phase", choices=("learning", "experience"), default="learning")
    x.add_argument("--weights", type=Path, metavar="FILE", help="W_bar for the experience phase")
    x.add_argument("--t-learn", type=_nonneg_float, metavar="S")
    x.add_argument("--t-exp", type=_nonneg_float, metavar="S")
    x.add_argument("--step", type=_positive_float, metavar="S")
    x.add_argument("--window", type=_positive_float, metavar="S")
    x.add_argument("--vehicles", type=_positive_int, metavar="N")
    x.add_argument("--fmus", type=Path, metavar="DIR")
    x.add_argument("--flavour", choices=FLAVOURS, help="the FMUs in the archive: python (default) or native")
    x.add_argument("--fmi-version", type=int, choices=(2, 3),
                   help="the FMUs in the archive: 2 (default) or 3 (native; written as SSP 2.0, arrays in connectors)")
    x.add_argument("--ssp-version", type=int, choices=(1, 2),
                   help="1 (the default for FMI 2.0: what libcosim and ecos run) or 2 (the default for FMI 3.0)")
    x.add_argument("--element-connections", action="store_true",
                   help="FMI 3.0 (SSP 2.0): connect arrays element by element (startIndices/endIndices), not whole")

    c = sub.add_parser("compare", help="how two runs of one scenario differ (tracking RMS, W_bar)")
    c.set_defaults(execute=_cmd_compare)
    c.add_argument("a", type=Path, help="run folder (e.g. the co-simulation)")
    c.add_argument("b", type=Path, help="reference run folder (e.g. --engine monolithic)")

    r = sub.add_parser("run", help="run a scenario: learning, then experience")
    r.set_defaults(execute=_cmd_run)
    r.add_argument("scenario", nargs="?", default="paper",
                   help="built-in name (paper, ablation, fleet, pair), a TOML file or an SSP archive (default: paper)")
    r.add_argument("--out", type=Path, help="output folder (default: results/<scenario name>)")
    r.add_argument("--engine", choices=("cosim", "monolithic"), default="cosim",
                   help="cosim (default): the FMUs run by the master; monolithic: the reference simulator, the whole "
                        "closed loop as one ODE (no FMUs)")
    r.add_argument("--t-learn", type=_nonneg_float, metavar="S", help="learning phase [s]")
    r.add_argument("--t-exp", type=_nonneg_float, metavar="S", help="experience phase [s]")
    r.add_argument("--step", type=_positive_float, metavar="S", help="communication step [s]")
    r.add_argument("--window", type=_positive_float, metavar="S", help="W_bar window, ending with learning [s]")
    r.add_argument("--output-interval", type=_positive_float, metavar="S", help="recording interval [s]")
    r.add_argument("--series", choices=SERIES_FORMATS,
                   help="the time series' format: auto (default: CSV up to 64 vehicles, Parquet above), csv or parquet")
    r.add_argument("--stepping", choices=("feedthrough", "jacobi"), help="master algorithm")
    r.add_argument("--loop", choices=LOOPS, type=_loop,
                   help="who steps the FMUs: the compiled loop (default) or the interpreted loop, written in Python "
                        "(same results, slower; 'python' is accepted as its former name)")
    r.add_argument("--vehicles", type=_positive_int, metavar="N", help="fleet size (fleet scenario)")
    r.add_argument("--weights", type=Path, metavar="FILE", help="skip learning: experience from a weights.npz")
    r.add_argument("--fmus", type=Path, metavar="DIR",
                   help="folder with the FMUs (plant, observer, controller, reference, and the sensor when the "
                        "scenario has one; default: the build cache)")
    r.add_argument("--flavour", choices=FLAVOURS,
                   help="the built-in FMUs: python (default) or native (overrides the scenario's [fmus] flavour)")
    r.add_argument("--interface-type", choices=("cs", "me"),
                   help="cs: co-simulation, each FMU integrates itself (default); me: model exchange, the master "
                        "integrates every FMU with one RK4 (native FMUs; overrides [fmus] interface_type)")
    r.add_argument("--fmi-version", type=int, choices=(2, 3),
                   help="the built-in FMUs' FMI version: 2 (default) or 3 (native; overrides [fmus] fmi_version)")
    r.add_argument("--integrator", choices=("rk4", "cvode"),
                   help="model exchange's integrator: rk4, fixed step at the communication step (default), or cvode, "
                        "variable step with error control (--rtol, --atol); overrides [simulation] integrator")
    r.add_argument("--rtol", type=_positive_float, metavar="R", help="cvode's relative tolerance (default 1e-8)")
    r.add_argument("--atol", type=_positive_float, metavar="A", help="cvode's absolute tolerance (default 1e-10)")
    r.add_argument("--cvode-method", choices=("adams", "bdf"),
                   help="cvode's method: adams, fixed-point iteration (default), or bdf, Newton with SPGMR")
    r.add_argument("--distributed", action="store_true",
                   help="split the vehicles over MPI ranks (run under mpiexec -n P; needs the mpi extra)")
    r.add_argument("--checkpoint-every", type=_positive_float, metavar="S",
                   help="write a checkpoint every S simulated seconds of each phase (and where SIGINT, SIGTERM or "
                        "SIGUSR1 stops the run), to continue it with --resume after a kill, a time limit or a power "
                        "loss (overrides [simulation] checkpoint_every)")
    r.add_argument("--resume", action="store_true",
                   help="continue the run in --out from its newest checkpoint (the same arguments as the run that "
                        "wrote it); with none, start the run")
    r.add_argument("--replace", action="store_true",
                   help="let this run replace a complete run of another kind in --out (an SSP archive's run and a "
                        "scenario's)")
    r.add_argument("--no-figures", action="store_true", help="do not draw the figures")
    r.add_argument("--quiet", action="store_true", help="no progress bar")

    s = sub.add_parser("sweep", help="run a grid of scenario variants, each point a separate process")
    s.set_defaults(execute=_cmd_sweep)
    s.add_argument("scenario", help="built-in name (paper, ablation, fleet, pair), a TOML file, or noise-study "
                                    "(the built-in study of epsilon against noise and sampling)")
    s.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY=VALUES",
                   help="e.g. observer.eps=0.005,0.01 or simulation.step=logspace(-3.3,-2.7,3); repeat for a grid")
    s.add_argument("--jobs", type=_positive_int, metavar="N", help="points at a time (default: the cores)")
    s.add_argument("--out", type=Path, help="output folder (default: results/sweep-<scenario name>)")
    s.add_argument("--metric", default="learning_tracking_rms_max", help="the metric of the figures")
    s.add_argument("--vehicles", type=_positive_int, metavar="N", help="fleet size (fleet scenario)")
    s.add_argument("--distributed", action="store_true",
                   help="spread the points over MPI ranks (run under mpiexec -n P; needs the mpi extra)")
    s.add_argument("--flavour", choices=FLAVOURS, help="the built-in FMUs of every point: python or native")
    s.add_argument("--fmi-version", type=int, choices=(2, 3), help="the built-in FMUs' FMI version: 2 or 3 (native)")
    s.add_argument("--checkpoint-every", type=_positive_float, metavar="S",
                   help="each point checkpoints every S simulated seconds; run the same sweep again to continue the "
                        "points a stop left incomplete from their last checkpoints")
    s.add_argument("--quiet", action="store_true", help="no progress bar")
    return p


def _cmd_sweep(args) -> int:
    from .scenario import BUILTINS, ScenarioError, builtin, load_scenario
    from .sweep import run_sweep

    name = args.scenario
    study = name == "noise-study"
    if study:
        if args.sets:
            raise ScenarioError("noise-study is a fixed sweep; it takes no --set (sweep 'pair' with your own --set)")
        rs = builtin("pair")
    elif name in BUILTINS:
        if args.vehicles is not None and name == "fleet":
            from .memory import check_building

            check_building(args.vehicles)
        rs = builtin(name, args.vehicles)
    elif args.vehicles is not None:
        raise ScenarioError("--vehicles applies to the built-in 'fleet' scenario only")
    else:
        rs = load_scenario(Path(name))
    dist = None
    if args.distributed:
        from .pipeline import mpi_world

        dist = mpi_world()
    if args.flavour is not None or args.fmi_version is not None:
        from .scenario import with_overrides

        rs = with_overrides(rs, flavour=args.flavour, fmi_version=args.fmi_version)
    if rs.model.fmus.fmi_version == 3 and rs.model.fmus.flavour != "native":
        from .pipeline import SettingError

        raise SettingError("`fmus.fmi_version` 3 needs the native FMUs (`fmus.flavour` native): PythonFMU builds "
                           "FMI 2.0")
    progress = not args.quiet and sys.stderr.isatty()
    if study:
        from .sweep import run_noise_study

        out = args.out or Path("results") / "noise-study"
        from .run_folder import check_output_folder

        check_output_folder(out)
        code = run_noise_study(rs, out, jobs=args.jobs, progress=progress, dist=dist)
        if dist is None or dist.Get_rank() == 0:
            print((out / "noise-study.md").read_text())
        return code
    out = args.out or Path("results") / f"sweep-{rs.model.name}"
    from .run_folder import check_output_folder

    check_output_folder(out)
    code = run_sweep(rs, args.sets, out, jobs=args.jobs, metric=args.metric, progress=progress, dist=dist,
                     checkpoint_every=args.checkpoint_every)
    if dist is None or dist.Get_rank() == 0:
        print(f"sweep of '{rs.model.name}': {out / 'sweep.csv'}")
    return code


def _cmd_build(args) -> int:
    from cdl_fmu.build import validate

    from .pipeline import build_fmus
    from .run_folder import check_output_folder

    check_output_folder(args.out)
    paths = build_fmus(args.out, flavour=args.flavour, fmi_version=args.fmi_version)
    bad = 0
    for p in paths:
        problems = validate(p)
        bad += len(problems)
        print(f"{p}: {'ok' if not problems else f'{len(problems)} problem(s)'}")
    return 1 if bad else 0


def _cmd_validate(args) -> int:
    from .validate import validate_fmu_file

    files = list(args.fmus)
    if not files and (args.flavour or args.fmi_version):
        from .pipeline import builtin_fmus

        flavour = args.flavour or ("native" if args.fmi_version == 3 else "python")
        files = sorted(builtin_fmus(flavour, args.fmi_version or 2).glob("*.fmu"))
    files = files or sorted(Path("fmus").glob("*.fmu"))
    if not files:
        print("cdl-cosim: error: no FMU given and none in fmus/ (run 'cdl-cosim build' first)", file=sys.stderr)
        return EXIT_BAD_INPUT
    total = 0
    for f in files:
        if f.suffix == ".ssp":
            from .ssp import ssp_problems

            problems = ssp_problems(f)
        else:
            problems = validate_fmu_file(f)
        total += len(problems)
        print(f"{f}: {'ok' if not problems else f'{len(problems)} problem(s)'}")
        for prob in problems:
            print(f"  - {prob}")
    return 1 if total else 0


def _cmd_export_controller(args) -> int:
    from cdl_fmu.build import validate

    from .export import export_controller

    if args.out.suffix != ".fmu":
        from .scenario import ScenarioError

        raise ScenarioError(f"{args.out}: the output must be a .fmu file")
    from .pipeline import checked_flavour
    from .run_folder import check_output_file

    checked_flavour(args.flavour, args.fmi_version)  # the controller is built on its own: no cache needed
    check_output_file(args.out)
    path = export_controller(args.weights, args.vehicle, args.out, flavour=args.flavour, fmi_version=args.fmi_version)
    problems = validate(path)
    print(f"{path}: trained controller of vehicle {args.vehicle}; "
          f"{'validates with zero problems' if not problems else f'{len(problems)} problem(s)'}")
    return 1 if problems else 0


def _cmd_export_ssp(args) -> int:
    from .pipeline import builtin_fmus
    from .scenario import ScenarioError
    from .ssp import export_ssp
    from .weights import load_weights

    if args.out.suffix != ".ssp":
        raise ScenarioError(f"{args.out}: the output must be a .ssp file")
    from .run_folder import check_output_file

    check_output_file(args.out)
    args.output_interval = args.stepping = None
    rs = _resolve_scenario(args)
    fmi_version = rs.model.fmus.fmi_version
    ssp_version = args.ssp_version or (2 if fmi_version == 3 else 1)
    if fmi_version == 3 and ssp_version == 1:
        raise ScenarioError("--fmi-version 3 with --ssp-version 1: an SSP 1.0 connector is a scalar, and an FMI 3.0 "
                            "FMU's arrays (W_hat, neighbour_sum) have no scalar variables to connect; write SSP 2.0 "
                            "(the default for FMI 3.0), or export the FMI 2.0 FMUs")
    if args.element_connections and fmi_version != 3:
        raise ScenarioError("--element-connections: only the FMI 3.0 FMUs have arrays to connect element by element "
                            "(give --fmi-version 3)")
    W = load_weights(args.weights, rs.n, rs.fleet.lattice) if args.weights is not None else None
    flavour = rs.model.fmus.flavour
    fmu_dir = args.fmus or builtin_fmus(flavour, fmi_version)
    path = export_ssp(rs, args.out, fmu_dir, args.phase, W, ssp_version, args.element_connections)
    if ssp_version == 1:
        from .ssp import read_ssp_system

        read_ssp_system(path)  # validates against the SSP 1.0 schema (SSP 2.0: export_ssp checked it)
    print(f"{path}: {args.phase} phase of '{rs.model.name}', {rs.n} vehicles; valid SSP {ssp_version}.0")
    return 0


def _cmd_compare(args) -> int:
    from .compare import compare_runs

    d = compare_runs(args.a, args.b)
    print(f"{args.a} ({d['kinds'][0]}) against {args.b} ({d['kinds'][1]}):")
    for k, v in d.items():
        if not isinstance(v, list) or k in ("engines", "kinds"):
            continue
        metres = k.endswith("_m")
        shown = v if len(v) <= 8 else None  # a large fleet: the largest only (every vehicle's: the returned dict)
        each = "" if shown is None else ", ".join(f"{x:.3g} m" if metres else f"{x * 100:.2f} %" for x in shown) + "  "
        print(f"  {k}: {each}(max {max(v):.3g} m)" if metres else f"  {k}: {each}(max {max(v) * 100:.2f} %)")
    return 0


def _resolve_scenario(args, settings=None):
    """The scenario of ``args`` with its flags applied; the built-in fleet checked from its size first (for the run of
    ``settings``, or for building it), before anything of it is built."""
    from .scenario import BUILTINS, ScenarioError, builtin, load_scenario, with_overrides

    overrides = dict(flavour=getattr(args, "flavour", None), interface_type=getattr(args, "interface_type", None),
                     fmi_version=getattr(args, "fmi_version", None), step=args.step, t_learn=args.t_learn,
                     t_exp=args.t_exp, wbar_window=args.window, output_interval=args.output_interval,
                     series=getattr(args, "series", None), stepping=args.stepping, loop=getattr(args, "loop", None),
                     integrator=getattr(args, "integrator", None), rtol=getattr(args, "rtol", None),
                     atol=getattr(args, "atol", None), cvode_method=getattr(args, "cvode_method", None))
    name = args.scenario
    # a bare built-in name is always the built-in (even beside a folder or file of that name, such as an
    # earlier run's --out pair); anything else is a scenario file: write ./pair for a file named pair
    if name not in BUILTINS and Path(name).is_dir():
        raise ScenarioError(f"{name}: is a folder, not a scenario file (built-ins: {', '.join(BUILTINS)}; "
                            f"or a .toml path, e.g. {Path(name) / 'scenario.toml'})")
    if name not in BUILTINS and (name.endswith(".toml") or Path(name).exists()):
        if args.vehicles is not None:
            raise ScenarioError("--vehicles applies to the built-in 'fleet' scenario only")
        rs = load_scenario(Path(name))
    else:
        if args.vehicles is not None and name != "fleet":
            raise ScenarioError("--vehicles applies to the built-in 'fleet' scenario only")
        if args.vehicles is not None:
            from .memory import check_building
            from .pipeline import check_fleet

            if settings is not None:
                check_fleet(args.vehicles, settings, **overrides)
            else:
                check_building(args.vehicles)
        rs = builtin(name, args.vehicles)
    return with_overrides(rs, **overrides)


#: what ``cdl-cosim run X.ssp`` cannot honour (the archive is the system: its FMUs, their values and its experiment)
_NOT_FOR_SSP = {"engine": ("--engine", "cosim"), "flavour": ("--flavour", None), "vehicles": ("--vehicles", None),
                "series": ("--series", None), "weights": ("--weights", None), "fmus": ("--fmus", None),
                "fmi_version": ("--fmi-version", None), "window": ("--window", None), "t_exp": ("--t-exp", None),
                "distributed": ("--distributed", False)}


def _cmd_run_ssp(args) -> int:
    from .pipeline import RunSettings, SspSettings, run_ssp
    from .scenario import ScenarioError

    for key, (flag, default) in _NOT_FOR_SSP.items():
        value = getattr(args, key)
        if value != default and not (key == "series" and value == "csv"):
            why = {"--engine": "an SSP archive runs its own FMUs (the monolithic engine has none)",
                   "--series": "an SSP run writes its series as CSV (ssp.csv)",
                   "--t-exp": "an SSP archive is one phase: its stop time is --t-learn (or the archive's)",
                   "--window": "the W_bar window is a parameter of the archive's controllers",
                   "--distributed": "an SSP archive runs in one process"}.get(
                flag, "the archive says which FMUs run and with what values; export another with cdl-cosim "
                      "export-ssp")
            raise ScenarioError(f"{flag}: {args.scenario} is an SSP archive: {why}")
    if args.interface_type == "me" and args.stepping:
        raise ScenarioError("--stepping: a model-exchange run is integrated by the master (--integrator rk4 or "
                            "cvode), not stepped")
    path = Path(args.scenario)
    out = args.out or Path("results") / f"{path.stem}-ssp"
    outcome = run_ssp(path, out, RunSettings(figures=False, progress=not args.quiet and sys.stderr.isatty(),
                                             quiet=args.quiet, checkpoint_every=args.checkpoint_every,
                                             resume=args.resume, replace=args.replace),
                      SspSettings(stepping=args.stepping or "feedthrough", loop=args.loop or "compiled",
                                  step=args.step, t_stop=args.t_learn, output_interval=args.output_interval or 0.02,
                                  interface=args.interface_type or "cs", integrator=args.integrator or "rk4",
                                  rtol=args.rtol, atol=args.atol, cvode_method=args.cvode_method))
    if outcome.exit_code:
        from .runner import incomplete_message

        print(f"cdl-cosim: {incomplete_message(outcome, out)}", file=sys.stderr)
        return outcome.exit_code
    m = outcome.metrics
    from .runner import describe

    print(f"{path}: {m['steps']} steps of {m['step']:g} s in {m['wall_time_s']:.1f} s ({describe(m)}); outputs in "
          f"{out}")
    return 0


def _cmd_run(args) -> int:
    from .pipeline import RunSettings, run

    if args.scenario.endswith(".ssp"):
        return _cmd_run_ssp(args)
    settings = RunSettings(engine=args.engine, weights=args.weights, fmus=args.fmus, distributed=args.distributed,
                           figures=not args.no_figures, progress=not args.quiet and sys.stderr.isatty(),
                           quiet=args.quiet, checkpoint_every=args.checkpoint_every, resume=args.resume,
                           replace=args.replace)
    rs = _resolve_scenario(args, settings)
    given = [f for f, k in (("--rtol", "rtol"), ("--atol", "atol"), ("--cvode-method", "cvode_method"))
             if getattr(args, k, None) is not None]
    if given and not (rs.model.fmus.interface_type == "me" and rs.model.simulation.integrator == "cvode"):
        from .scenario import ScenarioError

        raise ScenarioError(f"{', '.join(given)}: cvode's settings; add --integrator cvode (with --interface-type me)")
    out = args.out or Path("results") / rs.model.name
    outcome = run(rs, out, settings)
    if not _is_root():  # a rank other than 0 of a distributed run: rank 0 reports
        return outcome.exit_code
    if outcome.exit_code:
        from .runner import incomplete_message

        print(f"cdl-cosim: {incomplete_message(outcome, out)}", file=sys.stderr)
        return outcome.exit_code
    _summary(outcome.metrics, out)
    return 0


def _summary(m: dict, out: Path) -> None:
    def fmt(xs):
        if len(xs) > 8:  # a large fleet: the spread, not every vehicle (all are in metrics.json)
            import statistics

            return (f"median {statistics.median(xs):.4g} m (min {min(xs):.4g}, max {max(xs):.4g}) "
                    f"over {len(xs)} vehicles")
        return "[" + ", ".join(f"{x:.4g}" for x in xs) + "] m"

    from .runner import describe

    print(f"{m['scenario']} ({describe(m)}; step {m['step']:g} s, {m['steps']} steps, {m['wall_time_s']:.1f} s wall)")
    for key in ("learning", "learning_noncooperative"):
        if key in m:
            print(f"  {key}: tracking RMS {fmt(m[key]['tracking_rms'])}, weight spread {m[key]['weight_spread']:.3g}")
    for key in ("experience", "experience_noncooperative", "experience_no_nn"):
        if key in m:
            print(f"  {key}: tracking RMS {fmt(m[key]['tracking_rms'])}")
    if m.get("integrator") == "cvode":  # model exchange's integrator and its work, phase by phase
        from .runner import work_line

        for key in [k for k in m if isinstance(m[k], dict) and "work" in m[k]]:
            print(f"  {key}: {work_line(m[key]['work'])}")
    if "ablation" in m and "no_nn_over_cooperative" in m["ablation"]:
        a = m["ablation"]
        print(f"  ablation: no NN / cooperative = {a['no_nn_over_cooperative']:.1f}x, "
              f"non-cooperative / cooperative = {a['noncooperative_over_cooperative']:.1f}x")
    print(f"  outputs in {out}")


#: the settings a flag of ``cdl-cosim run`` (and its siblings) sets
FLAGS = {"engine": "--engine", "weights": "--weights", "fmus": "--fmus", "distributed": "--distributed",
         "simulation.checkpoint_every": "--checkpoint-every", "resume": "--resume", "replace": "--replace",
         "vehicles": "--vehicles",
         "fmus.flavour": "--flavour", "fmus.interface_type": "--interface-type", "fmus.fmi_version": "--fmi-version",
         "simulation.step": "--step", "simulation.t_learn": "--t-learn", "simulation.t_exp": "--t-exp",
         "simulation.wbar_window": "--window", "simulation.output_interval": "--output-interval",
         "simulation.stepping": "--stepping", "simulation.loop": "--loop", "simulation.series": "--series",
         "simulation.integrator": "--integrator", "simulation.rtol": "--rtol", "simulation.atol": "--atol",
         "simulation.cvode_method": "--cvode-method"}
_KEYS = re.compile(r"\b(simulation\.(?:step|t_learn|t_exp|wbar_window|output_interval|stepping|loop|series|integrator|"
                   r"rtol|atol|cvode_method|checkpoint_every))\b(?! \()")


def _in_flags(exc: BaseException) -> str:
    """A bad input's line as the command line says it: a run's settings by their flags (--weights, not weights), and
    a scenario key a flag also sets with that flag beside it (simulation.wbar_window (--window): ...)."""
    from .pipeline import SettingError

    if isinstance(exc, SettingError):
        return exc.render(FLAGS)
    return _KEYS.sub(lambda m: f"{m.group(1)} ({FLAGS[m.group(1)]})", str(exc))


def _is_root() -> bool:
    """False only on MPI ranks other than 0 (mpi4py already imported by --distributed)."""
    mpi = sys.modules.get("mpi4py.MPI")
    return mpi is None or mpi.COMM_WORLD.Get_rank() == 0


def main(argv: Optional[List[str]] = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    from cdl_fmu.core.params import ParameterError

    from .fmi_master.errors import BadInput

    try:
        return args.execute(args)
    except (BadInput, ParameterError) as exc:  # every bad input, and nothing else: one line, exit 2
        if _is_root():  # under mpiexec every rank finds the same problem: one line, from rank 0
            print(f"cdl-cosim: error: {_in_flags(exc)}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print("cdl-cosim: interrupted", file=sys.stderr)
        return 130
    except OSError as exc:  # a disk that cannot take a file (full, read-only, no permission): one line, exit 1
        from cdl_fmu.files import DISK_ERRNOS, describe_os_error

        if exc.errno not in DISK_ERRNOS:
            raise
        if _is_root():
            print(f"cdl-cosim: error: writing {describe_os_error(exc)}", file=sys.stderr)
        return 1


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
