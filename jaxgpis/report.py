"""One self-contained HTML page of a ``jaxgpis explore`` folder (plotly, optional extra ``report``).

The page holds an interactive 3-D view per strategy (first seed): the learned surface coloured by
its GP variance (eq. 4), samples of the true surface, the probe's path and its contacts (or
touches), a selector between the strategies, the Fig. 3e/3f curves (uncertainty measure eq. 8 and
Hausdorff distance against travel, one line per run) and the summary table. plotly.js is inlined,
so the file opens offline and can be mailed as it is.

Reads only the folder's own files: ``explore_settings.json``, ``runs.jsonl`` with ``runs/*.npz``
(:func:`jaxgpis.experiments.load_run`) and ``<tag>_truth_points.npy``.
"""

from __future__ import annotations

import html
import math
from pathlib import Path

import numpy as np

from jaxgpis.io import FileFormatError, atomic_write, read_json, read_jsonl

__all__ = ["build_html", "write_report"]

_COLORS = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2")


def _plotly():
    try:
        import plotly
        import plotly.graph_objects as go
        from plotly.subplots import make_subplots
    except ImportError as e:
        raise ImportError("the HTML report needs plotly: pip install 'jaxgpis[report]'") from e
    return plotly, go, make_subplots


def _load(folder: Path):
    from jaxgpis.experiments import finished_runs

    settings = read_json(folder / "explore_settings.json")
    if not isinstance(settings, dict) or "tag" not in settings:
        raise FileFormatError(f"{folder / 'explore_settings.json'}: not jaxgpis explore settings")
    runs = finished_runs(read_jsonl(folder / "runs.jsonl"), folder / "runs")
    if not runs:
        raise FileFormatError(f"{folder}: no finished run in runs.jsonl")
    truth_file = folder / f"{settings['tag']}_truth_points.npy"
    truth = np.load(truth_file) if truth_file.is_file() else np.zeros((0, 3))
    summary_file = folder / f"{settings['tag']}_summary.json"
    summary = read_json(summary_file) if summary_file.is_file() else {}
    return settings, runs, truth, summary


def _scene_figure(go, runs: dict, truth: np.ndarray, title: str):
    """The 3-D view: one group of traces per strategy (first seed), a button to pick one."""
    seed0 = min(k for _, k in runs)
    groups = [(s, r) for (s, k), r in runs.items() if k == seed0]
    traces, owner = [], []
    if len(truth):
        traces.append(
            go.Scatter3d(
                x=truth[:, 0], y=truth[:, 1], z=truth[:, 2], mode="markers", name="true surface",
                marker={"size": 1.5, "color": "#888", "opacity": 0.35},
            )
        )  # fmt: skip
        owner.append(None)
    for g, (strat, r) in enumerate(groups):
        vis = g == 0
        m = r.mesh
        if m is not None and not m.is_empty:
            V, F = np.asarray(m.vertices), np.asarray(m.faces)
            var = np.zeros(len(V)) if m.variance is None else np.asarray(m.variance)
            traces.append(
                go.Mesh3d(
                    x=V[:, 0], y=V[:, 1], z=V[:, 2], i=F[:, 0], j=F[:, 1], k=F[:, 2],
                    intensity=var, colorscale="RdBu_r", name=f"{strat}: learned surface",
                    colorbar={"title": {"text": "GP variance"}}, opacity=0.75, visible=vis,
                    showlegend=True, flatshading=False,
                )
            )  # fmt: skip
            owner.append(g)
        P = np.asarray(r.path).reshape(-1, 3)
        if len(P):
            traces.append(
                go.Scatter3d(
                    x=P[:, 0], y=P[:, 1], z=P[:, 2], mode="lines", name=f"{strat}: path",
                    line={"color": "black", "width": 3}, visible=vis,
                )
            )  # fmt: skip
            owner.append(g)
        C = np.asarray(r.touches).reshape(-1, 3)
        if len(C) == 0:
            C = P[np.asarray(r.in_contact, bool)] if len(P) else C
        if len(C):
            traces.append(
                go.Scatter3d(
                    x=C[:, 0], y=C[:, 1], z=C[:, 2], mode="markers", name=f"{strat}: contacts",
                    marker={"size": 2.5, "color": "#111"}, visible=vis,
                )
            )  # fmt: skip
            owner.append(g)
    fig = go.Figure(traces)
    buttons = [
        {
            "label": strat,
            "method": "update",
            "args": [{"visible": [o is None or o == g for o in owner]}],
        }
        for g, (strat, _) in enumerate(groups)
    ]
    fig.update_layout(
        title=title,
        height=640,
        margin={"l": 0, "r": 0, "t": 50, "b": 0},
        scene={"aspectmode": "data", "xaxis_title": "x [m]", "yaxis_title": "y [m]"},
        legend={"x": 0, "y": 0.92},
        updatemenus=[{"buttons": buttons, "x": 0.0, "y": 1.0, "xanchor": "left", "yanchor": "top"}],
    )
    return fig


def _curves_figure(go, make_subplots, runs: dict):
    """Fig. 3e/3f: U (eq. 8, log scale) and Hausdorff distance against travel, a line per run."""
    fig = make_subplots(
        rows=1, cols=2, subplot_titles=("uncertainty U (Fig. 3e)", "Hausdorff distance (Fig. 3f)")
    )
    strategies = list(dict.fromkeys(s for s, _ in runs))
    for (strat, seed), r in runs.items():
        color = _COLORS[strategies.index(strat) % len(_COLORS)]
        first = seed == min(k for s, k in runs if s == strat)
        for col, y in ((1, r.uncertainty), (2, r.hausdorff)):
            fig.add_trace(
                go.Scatter(
                    x=np.asarray(r.travel), y=np.asarray(y), mode="lines+markers",
                    name=strat, legendgroup=strat, showlegend=first and col == 1,
                    line={"color": color}, hovertext=f"{strat}, seed {seed}",
                ),
                row=1, col=col,
            )  # fmt: skip
    fig.update_xaxes(title_text="travel length [m]")
    fig.update_yaxes(title_text="U", type="log", row=1, col=1)
    fig.update_yaxes(title_text="Hausdorff [m]", row=1, col=2)
    fig.update_layout(height=420, margin={"t": 60})
    return fig


def _table_html(summary: dict) -> str:
    rows = summary.get("table") or []
    if not rows:
        return ""

    def cell(r, k):
        med, lo, hi = r[f"{k}_median"], r[f"{k}_min"], r[f"{k}_max"]
        if med is None or lo is None or hi is None:  # no finite value (e.g. no run touched)
            return "-"
        if r.get("seeds", 1) == 1 or (math.isclose(lo, hi) and math.isclose(med, lo)):
            return f"{med:.4f}"
        return f"{med:.4f} [{lo:.4f}, {hi:.4f}]"

    head = "<tr><th>strategy</th><th>travel [m]</th><th>seeds</th><th>U</th>"
    head += "<th>Hausdorff [m]</th></tr>"
    body = "".join(
        f"<tr><td>{html.escape(str(r['strategy']))}</td><td>{r['travel']:.2f}</td>"
        f"<td>{r['seeds']}</td><td>{cell(r, 'U')}</td><td>{cell(r, 'H')}</td></tr>"
        for r in rows
    )
    return f"<h2>Summary</h2><table>{head}{body}</table>"


def build_html(folder: str | Path) -> str:
    """The report page of an explore folder, as one HTML string with plotly.js inlined.

    Raises:
        FileFormatError: the folder's files are missing or unreadable.
        ImportError: plotly is not installed.
    """
    plotly, go, make_subplots = _plotly()
    folder = Path(folder)
    settings, runs, truth, summary = _load(folder)
    obj = html.escape(str(settings.get("object", settings["tag"])))
    scene = _scene_figure(go, runs, truth, f"{obj}: learned surface (colour: GP variance)")
    curves = _curves_figure(go, make_subplots, runs)
    cfg = {"displaylogo": False, "responsive": True}
    div3d = scene.to_html(full_html=False, include_plotlyjs=False, div_id="scene3d", config=cfg)
    div2d = curves.to_html(full_html=False, include_plotlyjs=False, div_id="curves", config=cfg)
    info = html.escape(
        f"budget {settings.get('budget')} m, physics {settings.get('physics')}, "
        f"model {settings.get('model')}, {len(runs)} runs"
    )
    style = (
        "body{font-family:sans-serif;margin:1em 2em;color:#222}"
        "table{border-collapse:collapse}td,th{border:1px solid #ccc;padding:3px 8px;"
        "text-align:right}"
    )
    return (
        "<!DOCTYPE html>\n<html><head><meta charset='utf-8'>"
        f"<title>jaxgpis: {obj}</title><style>{style}</style>"
        f"<script type='text/javascript'>{plotly.offline.get_plotlyjs()}</script></head>"
        f"<body><h1>jaxgpis explore {obj}</h1><p>{info}</p>{div3d}{div2d}"
        f"{_table_html(summary)}</body></html>\n"
    )


def write_report(folder: str | Path, out: str | Path | None = None) -> Path:
    """Write :func:`build_html` of ``folder`` to ``out`` (default ``folder/report.html``)."""
    out = Path(out) if out is not None else Path(folder) / "report.html"
    return atomic_write(out, build_html(folder))
