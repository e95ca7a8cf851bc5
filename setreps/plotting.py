"""Figures in the paper's style (Fig. 1-3): x1-x2 projections with obstacles in red, the
target in blue, the nominal trajectory in black, the state tube in light blue, the backward
reachable sets in grey and a closed-loop perturbed trajectory in orange."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any, Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.collections import PolyCollection  # noqa: E402
from matplotlib.patches import Rectangle  # noqa: E402

from .spec import ReachAvoidSpec  # noqa: E402

if TYPE_CHECKING:
    from .run import RunResult

#: At most this many Lambda_k are drawn in a figure (see ``drawn_steps``).
MAX_DRAWN_SETS = 150
COLORS = {"unsafe": "#d62728", "target": "#1f77b4", "nominal": "black", "tube": "#aed6f1",
          "sets": "#7f7f7f", "trajectory": "#ff7f0e"}


def _rect(box_lo: np.ndarray, box_hi: np.ndarray, dims: tuple[int, int], **kw: Any) -> Rectangle:
    a, b = dims
    return Rectangle((box_lo[a], box_lo[b]), box_hi[a] - box_lo[a], box_hi[b] - box_lo[b], **kw)


def draw_spec(ax: plt.Axes, spec: ReachAvoidSpec, dims: tuple[int, int]) -> None:
    """Unsafe boxes (red), target (blue), axes limited to the operating domain."""
    for i, box in enumerate(spec.unsafe):
        ax.add_patch(_rect(box.lo, box.hi, dims, facecolor=COLORS["unsafe"], alpha=0.8,
                           edgecolor="none", zorder=1.5, label="unsafe set" if i == 0 else None))
    ax.add_patch(_rect(spec.target.lo, spec.target.hi, dims, facecolor="none", hatch="//",
                       edgecolor=COLORS["target"], lw=1.5, zorder=1.6, label="target set"))
    a, b = dims
    ax.set_xlim(spec.operating.lo[a], spec.operating.hi[a])
    ax.set_ylim(spec.operating.lo[b], spec.operating.hi[b])
    ax.set_aspect("equal")
    ax.set_xlabel(f"$x_{a + 1}$")
    ax.set_ylabel(f"$x_{b + 1}$")


def draw_tube(ax: plt.Axes, centers: np.ndarray, radii: np.ndarray, dims: tuple[int, int]) -> None:
    """The state tube of Theorem 4 as light-blue boxes."""
    a, b = dims
    lo, hi = centers - radii, centers + radii
    polys = [[(lo[k, a], lo[k, b]), (hi[k, a], lo[k, b]), (hi[k, a], hi[k, b]), (lo[k, a], hi[k, b])]
             for k in range(len(centers))]
    ax.add_collection(PolyCollection(polys, facecolors=COLORS["tube"], edgecolors="none", alpha=0.35,
                                     label="state tube", zorder=1))


def draw_sets(ax: plt.Axes, polygons: Sequence[np.ndarray], label: str = "backward reachable sets") -> None:
    ax.add_collection(PolyCollection([np.asarray(p) for p in polygons if len(p) >= 3],
                                     facecolors=COLORS["sets"], edgecolors="#4d4d4d", linewidths=0.2,
                                     alpha=0.35, label=label, zorder=2))


def draw_path(ax: plt.Axes, x: np.ndarray, dims: tuple[int, int], kind: str, label: str) -> None:
    a, b = dims
    ax.plot(x[:, a], x[:, b], color=COLORS[kind], lw=1.3 if kind == "nominal" else 1.6, label=label,
            zorder=4 if kind == "trajectory" else 3)


def pick_rollout(run: "RunResult") -> np.ndarray | None:
    """A perturbed closed-loop trajectory to show: the first vertex-disturbance rollout (else
    the first complete one)."""
    rep = run.report
    if rep is None or rep.count == 0:
        return None
    order = [i for i, m in enumerate(rep.modes) if m == "vertex"] + list(range(rep.count))
    for i in order:
        if rep.feasible[i]:
            return rep.trajectories[i]
    return None


def figure_sets(problem, dims: tuple[int, int], polygons: Sequence[np.ndarray],
                trajectory: np.ndarray | None, title: str, path: str | Path) -> plt.Figure:
    """The paper's figure: obstacles, target, tube, sets, nominal and one closed-loop
    trajectory in the x_a-x_b plane, saved to ``path``."""
    spec = problem.spec
    a, b = dims
    span = spec.operating.hi[[a, b]] - spec.operating.lo[[a, b]]
    fig, ax = plt.subplots(figsize=(8, 8 * span[1] / span[0] + 1.0))
    draw_spec(ax, spec, dims)
    draw_tube(ax, problem.traj.x, problem.tubes.x_radius, dims)
    draw_sets(ax, polygons)
    draw_path(ax, problem.traj.x, dims, "nominal", "nominal trajectory")
    if trajectory is not None:
        draw_path(ax, trajectory[~np.isnan(trajectory).any(axis=1)], dims, "trajectory",
                  "closed-loop trajectory")
    ax.set_title(title)
    ax.legend(loc="upper left", fontsize=8, framealpha=0.9)
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)
    return fig


def drawn_steps(N: int) -> np.ndarray:
    """The k whose Lambda_k are drawn: all of them up to MAX_DRAWN_SETS, else evenly spaced
    ones including 0 and N (neighbouring sets overlap almost entirely; projecting a large
    constrained zonotope costs many LPs)."""
    if N + 1 <= MAX_DRAWN_SETS:
        return np.arange(N + 1)
    return np.unique(np.linspace(0, N, MAX_DRAWN_SETS).round().astype(int))


def figure_run(run: "RunResult", path: str | Path, title: str | None = None) -> plt.Figure:
    """Fig. 1 (or 2, 3) for one run, saved to ``path``; a run whose recursion stopped shows
    the part of the chain it computed."""
    dims = run.study.plot_dims
    chain = run.result if run.result is not None else getattr(run.error, "partial", None)
    polygons = [] if chain is None else [run.backend.project(chain.sets[k], dims)
                                         for k in drawn_steps(chain.N) if chain.sets[k] is not None]
    return figure_sets(run.problem, dims, polygons, pick_rollout(run),
                       title or f"{run.study.title}: {run.backend.name}", path)
