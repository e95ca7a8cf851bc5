"""``setreps figs``: the paper's figures and comparison tables, regenerated from runs.

Produces in ``out`` (default ``paper_figs/``):

- ``fig1_dubins_zonotope.png``  Fig. 1: Dubins car, zonotopes (the paper's computation);
- ``fig2_dubins_cz.png``        Fig. 2: Dubins car, constrained zonotopes, no reduction;
- ``fig3_quadrotor_zonotope.png`` Fig. 3: planar quadrotor, zonotopes;
- ``size_over_k.png``           inscribed-box radius of Lambda_k over k for every backend;
- ``table_comparison.md``       our figures next to the paper's (times, N, outcomes);
- ``zono_vs_cz.md``             the Section V-A comparison over k (common size, hull widths,
                                generators and constraints, seconds per step);
- ``all_backends.md``           one row per backend on the Dubins study;
- ``fraction_of_exact.md``      every backend against the exact H-polytopes (Section IV-C-1)
                                on a 61-step external nominal, where the exact chain is
                                practical (``OPTIONAL_FILES``: skipped, with a message, where
                                shared/external is absent).

Runs are cached in ``runs_dir``: a run folder that exists is redrawn from its serialized sets
(``sets.npz``) unless ``fresh`` is set.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import pandas as pd  # noqa: E402

from .errors import InputError, StudyFileError  # noqa: E402
from .run import redraw_figure, run_study  # noqa: E402
from .study import run_comparison  # noqa: E402
from .studyfile import builtin_studies_dir  # noqa: E402

#: The paper's reported figures (Section V; MATLAB 2019a on an AMD Ryzen 5 2500U, the CZ run on
#: an Intel i7-10510U).
PAPER: dict[str, dict[str, float | str]] = {
    "dubins": {"N": 260, "planning_s": 28.0, "tubes_s": 0.03, "brs_s": 36.0, "cz_brs_s": 2142.0,
               "controller_ms": 15.0},
    "quadrotor": {"N": 1190, "planning_s": 7.0, "tubes_s": 0.05, "brs_s": 144.0,
                  "controller_ms": "< 20"},
}
FILES = ("fig1_dubins_zonotope.png", "fig2_dubins_cz.png", "fig3_quadrotor_zonotope.png",
         "size_over_k.png", "table_comparison.md", "zono_vs_cz.md", "all_backends.md")
OPTIONAL_FILES = ("fraction_of_exact.md",)


def _comparison(name: str, spec: Path, runs_dir: Path, fresh: bool,
                jobs: int | None) -> tuple[pd.DataFrame, pd.DataFrame]:
    folder = runs_dir / name
    if fresh or not (folder / "runs.csv").exists():
        res = run_comparison(spec, folder, jobs=jobs)
        return res.runs, res.steps
    return pd.read_csv(folder / "runs.csv"), pd.read_csv(folder / "steps.csv")


def _run_dir(runs: pd.DataFrame, runs_dir: Path, name: str, label: str) -> Path:
    row = runs[runs["label"] == label]
    if row.empty:
        raise KeyError(f"comparison {name} has no run labelled {label!r}")
    return runs_dir / name / "runs" / str(row["run"].iloc[0])


def size_over_k(steps: pd.DataFrame, path: Path, title: str) -> plt.Figure:
    """Inscribed-box radius of Lambda_k against k, one line per run label."""
    fig, ax = plt.subplots(figsize=(9, 4.5))
    for label, part in steps.groupby("label", sort=False):
        part = part.sort_values("k")
        column = "inscribed_radius_exact" if part["inscribed_radius_exact"].notna().all() else "inscribed_radius"
        ax.semilogy(part["k"], part[column].clip(lower=1e-12), lw=1.3, label=label)
    ax.set_xlabel("k")
    ax.set_ylabel("largest inscribed max-norm box about $\\tilde x_k$")
    ax.set_title(title)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)
    return fig


def zono_vs_cz_table(steps: pd.DataFrame, every: int = 20) -> pd.DataFrame:
    """Section V-A over k: common size, hull widths, complexity and seconds for each variant,
    and the CZ-to-zonotope ratio of the inscribed-box radius."""
    base = steps[steps["backend"] == "zonotope"].set_index("k")
    rows = []
    ks = sorted(base.index)
    for k in ks[::every] + ([ks[-1]] if ks[-1] % every else []):
        row: dict[str, Any] = {"k": k}
        for label, part in steps.groupby("label", sort=False):
            r = part.set_index("k").loc[k]
            short = label.split(" (")[0].split(",")[0] if label.startswith("zonotope") else label
            row[f"{short}: radius"] = r["inscribed_radius_exact"]
            row[f"{short}: hull widths"] = " x ".join(
                f"{2 * r[c]:.3g}" for c in sorted(c for c in part.columns if c.startswith("hull_radius_")))
            row[f"{short}: gens/cons"] = f"{_count(r, 'generators')}/{_count(r, 'constraints')}"
            if label != base["label"].iloc[0]:
                row[f"{short} / zonotope"] = r["inscribed_radius_exact"] / base.loc[k, "inscribed_radius_exact"]
        rows.append(row)
    return pd.DataFrame(rows)


def _count(row: pd.Series, key: str) -> int:
    value = row.get(key, 0)
    return 0 if pd.isna(value) else int(value)


def comparison_table(dubins_runs: pd.DataFrame, quad: dict[str, Any], planning: dict[str, Any]) -> str:
    """Markdown: our figures next to the paper's."""
    z = dubins_runs[dubins_runs["backend"] == "zonotope"].iloc[0]
    cz = dubins_runs[dubins_runs["label"].str.contains("no reduction")].iloc[0]
    czr = dubins_runs[dubins_runs["label"].str.contains("inner reduction")].iloc[0]
    lines = [
        "| quantity | paper (MATLAB) | setreps |",
        "|---|---|---|",
        f"| Dubins N | {PAPER['dubins']['N']} | {int(z['N'])} |",
        f"| Dubins planning [s] | {PAPER['dubins']['planning_s']} | {planning.get('dubins', 'n/a')} |",
        f"| Dubins tubes [s] | {PAPER['dubins']['tubes_s']} | {z['tubes_seconds']:.2g} |",
        f"| Dubins zonotope BRS [s] | {PAPER['dubins']['brs_s']} | {z['brs_seconds']:.3g} |",
        f"| Dubins CZ BRS, no reduction [s] | {PAPER['dubins']['cz_brs_s']} | {cz['brs_seconds']:.3g} |",
        f"| Dubins CZ BRS, inner reduction [s] | - | {czr['brs_seconds']:.3g} |",
        f"| Dubins controller [ms] | {PAPER['dubins']['controller_ms']} | {z['controller_ms_median']:.3g} (median) |",
        f"| Dubins Lambda_0 contains x_0 | yes | {bool(z['lambda0_contains_x0'])} |",
        f"| Dubins rollouts unsafe / missed / infeasible | 0 / 0 / 0 (one shown) | "
        f"{int(z['unsafe'])} / {int(z['missed_target'])} / {int(z['infeasible'])} of {int(z['rollouts'])} |",
        f"| quadrotor N | {PAPER['quadrotor']['N']} | {quad.get('N')} |",
        f"| quadrotor planning [s] | {PAPER['quadrotor']['planning_s']} | {planning.get('quadrotor', 'n/a')} |",
        f"| quadrotor tubes [s] | {PAPER['quadrotor']['tubes_s']} | {quad.get('tubes_seconds', float('nan')):.2g} |",
        f"| quadrotor zonotope BRS [s] | {PAPER['quadrotor']['brs_s']} | {quad.get('brs_seconds', float('nan')):.3g} |",
        f"| quadrotor controller [ms] | {PAPER['quadrotor']['controller_ms']} | "
        f"{quad.get('controller_ms_median', float('nan')):.3g} (median) |",
        f"| quadrotor Lambda_0 contains x_0 | yes | {quad.get('lambda0_contains_x0')} |",
        f"| quadrotor rollouts unsafe / missed / infeasible | 0 / 0 / 0 (one shown) | "
        f"{quad.get('unsafe')} / {quad.get('missed_target')} / {quad.get('infeasible')} of {quad.get('rollouts')} |",
    ]
    return "\n".join(lines) + "\n"


def make_figures(out: str | Path = "paper_figs", runs_dir: str | Path = "runs/figs", *,
                 fresh: bool = False, jobs: int | None = None, quad_rollouts: int = 20,
                 zono_vs_cz: str | Path | None = None, all_backends: str | Path | None = None,
                 quadrotor: str | Path = "quadrotor", planning: bool = True,
                 exact_yardstick: str | Path | bool = True) -> list[Path]:
    """Regenerate every file of ``FILES`` (and of ``OPTIONAL_FILES`` where their data is
    there) in ``out``; returns their paths.

    ``zono_vs_cz`` and ``all_backends`` are comparison files (default: the built-in ones; the
    first needs runs labelled "zonotope (paper)", "CZ, no reduction (paper)" and "CZ, inner
    reduction"), ``quadrotor`` the study of Fig. 3; ``planning`` times the planner for the
    comparison table; ``exact_yardstick`` the comparison of ``fraction_of_exact.md`` (True: the
    built-in one, False: skip it)."""
    out, runs_dir = Path(out), Path(runs_dir)
    out.mkdir(parents=True, exist_ok=True)
    runs_dir.mkdir(parents=True, exist_ok=True)
    zc_runs, zc_steps = _comparison("zono_vs_cz", Path(zono_vs_cz or builtin_studies_dir() / "zono_vs_cz.toml"),
                                    runs_dir, fresh, jobs)
    all_runs, all_steps = _comparison("all_backends",
                                      Path(all_backends or builtin_studies_dir() / "all_backends.toml"),
                                      runs_dir, fresh, jobs)
    quad_dir = runs_dir / "quadrotor_zonotope"
    if fresh or not (quad_dir / "summary.json").exists():
        run_study(quadrotor, "zonotope", rollouts_count=quad_rollouts, out=quad_dir, on_error="record")
    quad = json.loads((quad_dir / "summary.json").read_text())
    redraw_figure(_run_dir(zc_runs, runs_dir, "zono_vs_cz", "zonotope (paper)"), out / FILES[0],
                  "Fig. 1: Dubins car, zonotopic backward reachable sets")
    redraw_figure(_run_dir(zc_runs, runs_dir, "zono_vs_cz", "CZ, no reduction (paper)"), out / FILES[1],
                  "Fig. 2: Dubins car, constrained-zonotopic sets (no reduction)")
    redraw_figure(quad_dir, out / FILES[2], "Fig. 3: planar quadrotor, zonotopic backward reachable sets")
    steps = pd.concat([zc_steps, all_steps[~all_steps["label"].isin(zc_steps["label"])]], ignore_index=True)
    size_over_k(steps, out / FILES[3], "Dubins car: size of Lambda_k over k, every backend")
    planning_seconds = _planning_seconds() if planning else {}
    (out / FILES[4]).write_text("# setreps against the paper\n\n" + comparison_table(zc_runs, quad, planning_seconds))
    (out / FILES[5]).write_text("# Zonotopes vs constrained zonotopes over k (Dubins, Section V-A)\n\n"
                                + zono_vs_cz_table(zc_steps).to_markdown(index=False, floatfmt=".4g") + "\n")
    cols = [c for c in ("label", "N", "lambda0_contains_x0", "brs_seconds", "controller_ms_median",
                        "inscribed_radius_exact_lambda0", "fraction_of_exact_radius",
                        "fraction_of_exact_volume", "inscribed_radius_lambda0", "unsafe",
                        "missed_target", "infeasible", "error")
            if c in all_runs]
    (out / FILES[6]).write_text("# Every backend on the Dubins study\n\n"
                                + all_runs[cols].to_markdown(index=False, floatfmt=".4g") + "\n")
    paths = [out / f for f in FILES]
    if exact_yardstick is not False:
        spec = builtin_studies_dir() / "exact_yardstick.toml" if exact_yardstick is True else Path(exact_yardstick)
        try:
            y_runs, y_steps = _comparison("exact_yardstick", spec, runs_dir, fresh, jobs)
        except (InputError, StudyFileError) as exc:  # the external nominal is not beside this checkout
            print(f"setreps figs: {OPTIONAL_FILES[0]} not regenerated: {exc}", file=sys.stderr)
        else:
            (out / OPTIONAL_FILES[0]).write_text(fraction_of_exact_page(y_runs, y_steps))
            paths.append(out / OPTIONAL_FILES[0])
    return paths


def fraction_of_exact_page(runs: pd.DataFrame, steps: pd.DataFrame, every: int = 10) -> str:
    """Markdown: per run, Lambda_0's fraction of the exact set (radius, volume) with its cost,
    then the radius fraction over k."""
    cols = [c for c in ("label", "N", "fraction_of_exact_radius", "fraction_of_exact_volume",
                        "inscribed_radius_exact_lambda0", "brs_seconds", "controller_ms_median",
                        "unsafe", "missed_target", "infeasible", "error") if c in runs]
    over_k = steps.pivot_table(index="k", columns="label", values="fraction_of_exact_radius", sort=False)
    ks = list(over_k.index)
    over_k = over_k.loc[ks[::every] + ([ks[-1]] if (len(ks) - 1) % every else [])]
    return ("# Every backend against the exact polytopes (Section IV-C-1)\n\n"
            "Fraction of exact: the exact inscribed max-norm box radius of Lambda_k about the "
            "nominal state (and the volume), divided by that of the exact H-polytope chain at "
            "the same k. Each chain runs on its own Algorithm 1 choices (the sizes differ: CZ "
            "uses the product of hull widths), so a fraction above 1 is possible and is not a "
            "soundness failure; on the same boxes the exact set contains every inner one "
            "(tests/test_hpolytope.py, `exact_chain`).\n\n"
            + runs[cols].to_markdown(index=False, floatfmt=".4g")
            + "\n\n## Radius fraction over k\n\n" + over_k.reset_index().to_markdown(index=False, floatfmt=".3g")
            + "\n")


def _planning_seconds() -> dict[str, str]:
    """Seconds to re-plan each committed nominal trajectory with its recorded settings."""
    import time

    from .planning import plan_nominal
    from .studyfile import load_study

    out = {}
    for name in ("dubins", "quadrotor"):
        study = load_study(name)
        nominal = study.nominal
        if "planner" not in nominal:
            continue
        t0 = time.perf_counter()
        plan_nominal(study.system, study.spec, nominal["planner"], seed=int(nominal.get("seed", 0)),
                     **nominal.get("planner_options", {}))
        out[name] = f"{time.perf_counter() - t0:.2g}"
    return out
