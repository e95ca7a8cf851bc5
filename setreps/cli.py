"""The ``setreps`` command line: a thin layer over the Python API.

Exit codes: 0 success, 1 the computation ran but failed its goal (an empty backward set, an
unsafe rollout, a controller failure), 2 bad input (study file, options, data, or a backend
that breaks the contract).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path
from typing import Sequence

from .errors import ContractError, InputError, SetrepsError, StudyFileError  # imports no NumPy

# One BLAS thread per process: the sets are small, the machine's cores go to parallel runs,
# and multi-threaded OpenBLAS was measured 20-30x slower on a shared 2-core machine. Set
# before NumPy is imported by any command.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")


#: Compiled (Numba) kernels every run uses, as (module file, function): their on-disk cache.
KERNELS = (("setreps/next_state_kernels.py", "solve_next_state"), ("backends/zonotope_kernels.py", "eq11_setup"))


def kernels_cached() -> bool:
    """Whether Numba's on-disk cache holds the kernels of KERNELS (``cache=True``: compiled
    once per machine and Python, beside their module in __pycache__)."""
    root = Path(__file__).resolve().parent.parent
    for module, function in KERNELS:
        path = root / module
        stem = f"{path.stem}.{function}-"
        if not any(f.name.startswith(stem) and f.suffix == ".nbc" for f in (path.parent / "__pycache__").glob("*.nbc")):
            return False
    return True


def _workers(value: str) -> int:
    """``--workers``: a count of at least 1, or 'auto' (``auto_workers``)."""
    if value == "auto":
        from .simulate import auto_workers

        return auto_workers()
    try:
        count = int(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"a number of processes or 'auto', got {value!r}") from None
    if count < 1:
        raise argparse.ArgumentTypeError(f"at least 1 process, got {count}")
    return count


def _cmd_run(args: argparse.Namespace) -> int:
    if not kernels_cached():  # before the imports: they compile the kernels of fixed signature
        print("setreps: first run on this machine: compiling the numerical kernels (Numba), about "
              "20 s of CPU before the first backward step and 40 s more before the first rollout "
              "(the controller's kernels); later runs reuse them", file=sys.stderr, flush=True)
    from .run import run_study

    out = Path(args.out) if args.out else Path("runs") / f"{Path(args.study).stem}_{args.backend}"
    run = run_study(args.study, args.backend, rollouts_count=args.rollouts, seed=args.seed, out=out,
                    on_error="record",
                    losses=args.losses or args.losses_every is not None or args.losses_yardstick is not None,
                    losses_every=args.losses_every or 1, losses_yardstick=args.losses_yardstick,
                    workers=args.workers, time_limit=args.time_limit)
    s = run.summary
    keys = ["study", "backend", "N", "lambda0_contains_x0", "tubes_seconds", "brs_seconds",
            "controller_ms_median", "rollouts", "unsafe", "missed_target", "infeasible", "fallbacks",
            "inscribed_radius_lambda0", "inscribed_radius_exact_lambda0", "losses_seconds", "error"]
    for key in keys:
        if key in s:
            value = s[key]
            print(f"{key:>30}: {value:.6g}" if isinstance(value, float) else f"{key:>30}: {value}")
    if s["controllability"]["verdict"] != "controllable":
        print(f"{'controllability':>30}: {s['controllability']['text']}")
    if "diagnosis" in s:
        print(f"{'why':>30}: {s['diagnosis']['text']}")
    if run.losses is not None:
        cols = ["operator", "steps_exact", "cumulative_median", "cumulative_min", "geomean_min", "worst_k"]
        print(run.losses.summary[cols].to_string(index=False, float_format="%.4g"))
    print(f"{'outputs':>30}: {out}")
    if isinstance(run.error, ContractError):  # a backend that breaks the contract (as in main)
        return 2
    return 0 if s["ok"] else 1


def _cmd_compare(args: argparse.Namespace) -> int:
    from .study import dask_executor, run_comparison

    out = Path(args.out) if args.out else Path("runs") / Path(args.spec).stem
    executor = client = None
    if args.executor == "dask":
        executor, client = dask_executor(args.scheduler, n_workers=args.jobs or 2)
    try:
        res = run_comparison(args.spec, out, executor=executor, jobs=args.jobs)
    finally:
        if client is not None:
            client.close()
    cols = [c for c in ("label", "N", "lambda0_contains_x0", "brs_seconds", "controller_ms_median",
                        "inscribed_radius_exact_lambda0", "unsafe", "missed_target", "infeasible", "error")
            if c in res.runs]
    table = res.runs[cols].copy()
    if "error" in table:
        table["error"] = table["error"].map(lambda e: e if not isinstance(e, str) else e.split(":")[0])
    print(table.to_string(index=False))
    print(f"tables in {out}")
    return 0 if res.runs.get("ok", False).all() else 1


def _cmd_plan(args: argparse.Namespace) -> int:
    import time

    from .planning import plan_nominal
    from .studyfile import load_study

    study = load_study(args.study)
    nominal = study.nominal
    planner = args.planner or nominal.get("planner")
    if planner is None:
        raise StudyFileError(f"study {study.name!r} names no planner ([nominal] planner = ...)")
    seed = args.seed if args.seed is not None else int(nominal.get("seed", 0))
    t0 = time.perf_counter()
    traj = plan_nominal(study.system, study.spec, planner, seed=seed,
                        **nominal.get("planner_options", {}))
    seconds = time.perf_counter() - t0
    out = Path(args.out) if args.out else Path(f"{study.name}_nominal_seed{seed}.npz")
    traj.meta["study"] = study.name
    traj.save(out)
    print(f"planned {study.name} with {planner!r}, seed {seed}: N = {traj.N} in {seconds:.2f} s -> {out}")
    return 0


def _cmd_figs(args: argparse.Namespace) -> int:
    from .figures import make_figures

    for path in make_figures(args.out, args.runs, fresh=args.fresh, jobs=args.jobs):
        print(path)
    return 0


def _cmd_bench(args: argparse.Namespace) -> int:
    if args.scaling:
        from .bench_scaling import run_from_args

        return run_from_args(args)
    if args.exact_growth:
        from .bench_hpolytope import DEFAULT_CAPS, parse_cap, write_growth

        out = Path(args.out) / f"hpolytope_growth_{Path(args.exact_growth).stem}.md"
        caps = [parse_cap(c) for c in args.cap] if args.cap else DEFAULT_CAPS
        command = (f"setreps bench --exact-growth {args.exact_growth} --step-budget {args.step_budget:g} "
                   f"--total-budget {args.total_budget:g}" + "".join(f" --cap {c}" for c in args.cap or ())
                   + (f" --cap-steps {args.cap_steps}" if args.cap_steps else ""))
        _, path = write_growth(args.exact_growth, out, command, step_budget=args.step_budget,
                               total_budget=args.total_budget, caps=caps, cap_steps=args.cap_steps,
                               progress=True)
        print(path.read_text())
        print(f"saved to {path}")
        return 0
    from .bench import run_benchmarks

    table = run_benchmarks(quick=args.quick, out=args.out)
    print(table.drop(columns=["detail"]).to_string(index=False, float_format=lambda v: f"{v:.4g}"))
    print(f"saved to {args.out}")
    return 0


def _cmd_export(args: argparse.Namespace) -> int:
    from .exchange import export_run

    print(f"saved to {export_run(args.run_dir, args.format, args.out)}")
    return 0


def _cmd_import(args: argparse.Namespace) -> int:
    from .exchange import import_file, write_sets_npz
    from .registry import get_backend

    backend = get_backend(args.backend)
    chain = import_file(args.file, args.format, backend, variable=args.variable, generator_tol=args.generator_tol)
    for where, report in chain.cleaned.items():
        print(f"{where}: dropped {report.generators_dropped} generators (a subset within Hausdorff distance "
              f"{report.hausdorff_bound:.3g}) and {report.rows_dropped} duplicate rows")
    print(f"N = {chain.N}: saved to {write_sets_npz(chain, backend, args.out)}")
    return 0


def _cmd_certify(args: argparse.Namespace) -> int:
    from .certify import certify_run, format_report

    report = certify_run(args.run_dir, rollouts=args.rollouts, seed=args.seed)
    print(format_report(report))
    return 0 if report.get("violations", 1) == 0 else 1


def _cmd_regress(args: argparse.Namespace) -> int:
    from . import regression

    if args.list:
        for case in regression.cases(args.select, args.slow):
            print(case.key)
        return 0
    failed = 0
    if args.action == "save":
        saved = regression.save(args.folder, select=args.select, include_slow=args.slow, rollouts=args.rollouts)
        for case, verdicts in saved:
            print(f"{case.key}: saved ({verdicts['seconds']:.1f} s, ok={verdicts['ok']})", flush=True)
        return 0
    for case, verdicts, diffs in regression.check(args.folder, select=args.select, include_slow=args.slow,
                                                  rollouts=args.rollouts,
                                                  tol=args.tol):
        failed += bool(diffs)
        print(f"{case.key}: {'DIFFERS' if diffs else 'same'} ({verdicts.get('seconds', 0):.1f} s)", flush=True)
        for d in diffs[:20]:
            print(f"    {d.what} {d.detail}")
    print(f"{failed} case(s) differ")
    return 1 if failed else 0


def _cmd_backends(args: argparse.Namespace) -> int:
    from .registry import describe_all

    entries = describe_all()
    if args.json:
        print(json.dumps(entries, indent=2, default=str))
        return 0
    for e in entries:
        print(f"{e['name']}  ({e['target']})")
        if "error" in e:
            print(f"    unavailable: {e['error']}")
            continue
        if e.get("description"):
            print(f"    {e['description']}")
        for op, tag in e["tags"].items():
            print(f"    {op:<24} {tag}")
        if e.get("options"):
            print("    options:")
            for name, o in e["options"].items():
                print(f"      {name} = {o['default']!r}: {o['accepts']}")
        if e.get("contract_error"):
            print(f"    REFUSED by the recursion: {e['contract_error']}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="setreps", description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="command", required=True)

    r = sub.add_parser("run", help="run one study on one backend: summary.json, steps.csv, figure.png")
    r.add_argument("study", help="a study file or the name of a built-in study (e.g. dubins)")
    r.add_argument("--backend", default="zonotope", help="a registered backend (see `setreps backends`)")
    r.add_argument("--out", help="output folder (default runs/STUDY_BACKEND)")
    r.add_argument("--rollouts", type=int, help="closed-loop rollouts (default: the study's)")
    r.add_argument("--seed", type=int, help="seed of the rollouts (default: the study's)")
    r.add_argument("--workers", type=_workers, default="auto",
                   help="processes for the rollouts, in groups of 256: a number, or 'auto' (the default: "
                        "the cores this process may use, at most 8); the same seed gives the same "
                        "rollouts with any number")
    r.add_argument("--time-limit", type=float, metavar="SECONDS",
                   help="stop the backward recursion in the step during which this many seconds pass, keeping "
                        "the sets it computed (default: the study's [backward] time_limit, else none)")
    r.add_argument("--losses", action="store_true",
                   help="also the loss attribution per step and operator (docs/losses.md)")
    r.add_argument("--losses-every", type=int, metavar="K",
                   help="the loss attribution at every K-th step only (k a multiple of K; implies --losses)")
    r.add_argument("--losses-yardstick", metavar="BACKEND",
                   help="also the chain against BACKEND's through the same boxes, e.g. hpolytope (implies --losses)")
    r.set_defaults(func=_cmd_run)

    c = sub.add_parser("compare", help="a comparison: study x backends x parameter grid -> tables")
    c.add_argument("spec", help="a comparison file (e.g. studies/zono_vs_cz.toml)")
    c.add_argument("--out", help="output folder (default runs/SPEC)")
    c.add_argument("--jobs", type=int, help="parallel runs (default: the number of CPUs)")
    c.add_argument("--executor", choices=("local", "dask"), default="local")
    c.add_argument("--scheduler", help="Dask scheduler address (default: a LocalCluster)")
    c.set_defaults(func=_cmd_compare)

    pl = sub.add_parser("plan", help="plan a nominal trajectory for a study (eq. 2 checked)")
    pl.add_argument("study", help="a study file or built-in study name")
    pl.add_argument("--seed", type=int, help="planner seed (default: the study's)")
    pl.add_argument("--planner", help="planner name (default: the study's)")
    pl.add_argument("--out", help="output .npz (default STUDY_nominal_seedS.npz)")
    pl.set_defaults(func=_cmd_plan)

    f = sub.add_parser("figs", help="regenerate the paper's figures and comparison tables")
    f.add_argument("--out", default="paper_figs", help="output folder (default paper_figs/)")
    f.add_argument("--runs", default="runs/figs", help="folder of the cached runs (default runs/figs)")
    f.add_argument("--fresh", action="store_true", help="recompute the runs even if cached")
    f.add_argument("--jobs", type=int, help="parallel runs")
    f.set_defaults(func=_cmd_figs)

    ce = sub.add_parser("certify", help="independently check a computed chain (RUN_DIR of setreps run)")
    ce.add_argument("run_dir", help="an output folder of `setreps run`")
    ce.add_argument("--rollouts", type=int, default=10000, help="closed-loop rollouts (default 10000)")
    ce.add_argument("--seed", type=int, default=0)
    ce.set_defaults(func=_cmd_certify)

    bb = sub.add_parser("bench", help="the benchmark suite (times next to in-process baselines)")
    bb.add_argument("--quick", action="store_true", help="Dubins only, one repeat")
    bb.add_argument("--out", default="runs/bench", help="where bench.csv and bench.md go")
    bb.add_argument("--exact-growth", metavar="STUDY",
                    help="instead: how far the exact H-polytope chain gets on STUDY, and what the inner cap costs")
    bb.add_argument("--step-budget", type=float, default=30.0, help="--exact-growth: stop after a step this long [s]")
    bb.add_argument("--total-budget", type=float, default=300.0, help="--exact-growth: stop after this long in all [s]")
    bb.add_argument("--cap", action="append", metavar="FACETS/VERTICES",
                    help="--exact-growth: an inner cap to measure (repeatable; default 200/400 and 100/200)")
    bb.add_argument("--cap-steps", type=int, default=0,
                    help="--exact-growth: run the capped chains this many steps if the exact one stops sooner")
    from .bench_scaling import add_arguments as add_scaling_arguments

    add_scaling_arguments(bb)
    bb.set_defaults(func=_cmd_bench)

    rg = sub.add_parser("regress",
                        help="save the chains and verdicts of every built-in run, or check the code against them")
    rg.add_argument("action", choices=("save", "check"))
    rg.add_argument("folder", help="where the fingerprints are (save) or were saved (check)")
    rg.add_argument("--select", metavar="REGEX", help="only the cases whose key matches")
    rg.add_argument("--rollouts", type=int, default=10, help="closed-loop rollouts per case (default 10)")
    rg.add_argument("--tol", type=float, default=1e-12, help="check: relative tolerance of the arrays")
    rg.add_argument("--slow", action="store_true", help="also the cases that take many minutes each")
    rg.add_argument("--list", action="store_true", help="print the case keys and stop")
    rg.set_defaults(func=_cmd_regress)

    ex = sub.add_parser("export", help="write a run's chain (Lambda_k, Phi_k, the tubes) for CORA or ZonoOpt")
    ex.add_argument("run_dir", help="an output folder of `setreps run` (or its sets.npz)")
    ex.add_argument("--format", required=True, choices=("cora", "zonoopt"))
    ex.add_argument("--out", required=True, help="cora: a .mat file; zonoopt: a folder of JSON files")
    ex.set_defaults(func=_cmd_export)

    im = sub.add_parser("import", help="read a CORA-layout .mat or ZonoOpt JSON set/chain into a sets.npz")
    im.add_argument("file", help="cora: a .mat file; zonoopt: a JSON set file, or a chain folder")
    im.add_argument("--format", required=True, choices=("cora", "zonoopt"))
    im.add_argument("--backend", required=True, help="the backend whose sets the file's sets become")
    im.add_argument("--out", required=True, help="the sets.npz to write (setreps.run.load_sets reads it)")
    im.add_argument("--variable", help="cora: the .mat variable holding the set(s) (default: the only one)")
    im.add_argument("--generator-tol", type=float, default=1e-12,
                    help="drop generators this small relative to the largest (default 1e-12)")
    im.set_defaults(func=_cmd_import)

    b = sub.add_parser("backends", help="list the registered backends and their operators' tags")
    b.add_argument("--json", action="store_true")
    b.set_defaults(func=_cmd_backends)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args))
    except (InputError, ContractError) as exc:  # bad input, or a backend that breaks the contract
        _report(exc)
        return 2
    except SetrepsError as exc:
        _report(exc)
        return 1


def _report(exc: BaseException) -> None:
    print(f"setreps: {type(exc).__name__}: {exc}", file=sys.stderr)
    for note in getattr(exc, "__notes__", []):
        print(f"  ({note})", file=sys.stderr)


if __name__ == "__main__":
    sys.exit(main())
