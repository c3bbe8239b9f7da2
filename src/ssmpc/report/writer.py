"""report.md and report.html of ``ssmpc reproduce``: tables, PNG figures and a discussion from the numbers.

The report is a list of blocks (heading, paragraph, table, image) rendered twice, as Markdown and as
a self-contained HTML page that references the PNGs in ``DIR/figures/`` by relative path.
"""

from __future__ import annotations

import html
import json
import math
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, TypeGuard

from matplotlib.figure import Figure

from ssmpc.datasets import atomic_path

__all__ = ["discussion", "report_blocks", "render_html", "render_markdown", "write_figures", "write_report"]

from ssmpc.report.records import ReproduceResults, as_results
from ssmpc.report.sections import Block, ablation_blocks, fmt, seed_blocks


def _first(mapping: Mapping[str, Any]) -> str | None:
    return next(iter(mapping), None)


# --------------------------------------------------------------------------- figures
def _exists(path: Any) -> TypeGuard[str | os.PathLike[str]]:
    return bool(path) and Path(path).exists()


def _prediction_series(path: str | os.PathLike[str]) -> Any:
    """The series the results wrote for the report (``write_prediction_series`` of
    :mod:`ssmpc.results.assemble`) as a one-run :class:`~ssmpc.models.comparison.PredictionComparison`."""
    from ssmpc.datasets import read_trajectories
    from ssmpc.models.comparison import PredictionComparison

    runs = read_trajectories(path)
    measured = [t for t in runs if t.metadata.get("series") == "measured"]
    predicted = [t for t in runs if t.metadata.get("series") != "measured"]
    if len(measured) != 1 or not predicted:
        raise ValueError(
            f"{path}: expected one measured run and the predicted ones; received {len(runs)} runs"
        )
    names = tuple(str(t.metadata["series"]) for t in predicted)
    return PredictionComparison(
        names=names,
        kinds=tuple(str(t.metadata.get("kind", "")) for t in predicted),
        measured=(measured[0],),
        predicted={n: (t,) for n, t in zip(names, predicted, strict=True)},
        metrics={},
        per_trajectory={
            n: ({"mean_error_mm": float(t.metadata["mean_error_mm"])},)
            for n, t in zip(names, predicted, strict=True)
        },
        start_index=0,
        horizon=None,
    )


def write_figures(
    results: ReproduceResults | Mapping[str, Any], out_dir: str | os.PathLike[str], render: bool = True
) -> dict[str, Path]:
    """Write every figure the results allow to ``DIR/figures``; ``{name: path}``.

    A figure whose data files are missing is skipped; ``render=False`` skips the MuJoCo picture.
    """
    from ssmpc.datasets import read_trajectories
    from ssmpc.report.figures import (
        CONTROLLER_COLOURS,
        plot_error_bars,
        plot_spot_errors,
        plot_spot_paths,
        plot_tracking_error,
        plot_tracking_path,
        save_png,
    )

    results = as_results(results)
    out = Path(out_dir)
    folder = out / "figures"
    folder.mkdir(parents=True, exist_ok=True)
    written: dict[str, Path] = {}
    if results.overall:
        fig, _ = plot_error_bars(results.overall)
        written["comparison"] = save_png(fig, folder / "comparison.png")
    models_info = results.section("models")
    references = list(results.section("config").get("references", []))
    shown = "figure8_4s" if "figure8_4s" in references else (references[0] if references else None)
    logs: dict[str, dict[str, Any]] = {}
    for design, controllers in models_info.items():
        logs[design] = {}
        for controller, info in controllers.items():
            path = info.get("files", {}).get("tracking")
            if _exists(path):
                by_name = {t.metadata.get("name"): t for t in read_trajectories(path)}
                if shown in by_name:
                    logs[design][controller] = by_name[shown]
    default = _first(models_info)
    # Fig. 3 row 1: tracking per controller on the default design
    if default and logs.get(default):
        row = logs[default]
        fig = Figure(figsize=(4.0 * len(row), 4.2), layout="constrained")
        axes = fig.subplots(1, len(row), squeeze=False)[0]
        for axis, (controller, log) in zip(axes, row.items(), strict=True):
            plot_tracking_path(log, controller, CONTROLLER_COLOURS.get(controller), ax=axis)
        fig.suptitle(f"Fig. 3 (row 1): tracking of {shown} on {default}")
        written["fig3_tracking"] = save_png(fig, folder / "fig3_tracking.png")
        fig, _ = plot_tracking_error(row)
        fig.axes[0].set_title(f"true-tip error over time, {shown} on {default}")
        written["tracking_error"] = save_png(fig, folder / "tracking_error.png")
    # Fig. 3 row 2: open-loop prediction comparison on held-out runs
    data = results.section("data")
    series = data.get(default, {}).get("files", {}).get("prediction_series") if default else None
    if _exists(series):
        from ssmpc.models.comparison import plot_prediction_comparison

        comparison = _prediction_series(series)
        fig, axes = plot_prediction_comparison(comparison, channels=("tip_y", "tip_z"))
        fig.suptitle(f"Fig. 3 (row 2): open-loop prediction of a held-out forced run, {default}")
        written["fig3_prediction"] = save_png(fig, folder / "fig3_prediction.png")
    # Fig. 4: learned submanifold and SSM-MPC tracking per design
    for design, controllers in models_info.items():
        info = controllers.get("SSM-MPC")
        decays_path = data.get(design, {}).get("files", {}).get("decays")
        if not info or not _exists(decays_path) or not _exists(info.get("files", {}).get("model")):
            continue
        from ssmpc.models import load_model
        from ssmpc.models.ssm.plots import plot_manifold

        model = load_model(info["files"]["model"])
        fig = Figure(figsize=(10.0, 4.4), layout="constrained")
        left = fig.add_subplot(1, 2, 1, projection="3d")
        plot_manifold(model, read_trajectories(decays_path), ax=left)
        left.set_title(f"learned submanifold (tip_z), {design}", fontsize="medium")
        right = fig.add_subplot(1, 2, 2)
        if "SSM-MPC" in logs.get(design, {}):
            plot_tracking_path(logs[design]["SSM-MPC"], "SSM-MPC", CONTROLLER_COLOURS["SSM-MPC"], ax=right)
        fig.suptitle(f"Fig. 4: {design}")
        written[f"fig4_{design}"] = save_png(fig, folder / f"fig4_{design}.png")
    # the laser-spot task
    series = {}
    for controller, v in results.laser_spot.get(default or "", {}).items():
        path = v.series_file
        if _exists(path):
            series[controller] = json.loads(Path(path).read_text(encoding="utf-8"))
    if series:
        fig, ax = plot_spot_errors(series)
        ax.set_title(f"laser spot on the moving tumour point, {default} (known motion)")
        written["laser_spot"] = save_png(fig, folder / "laser_spot.png")
    # per design: spot paths on the tissue face and spot error over time, both tumour modes
    for design, controllers in results.laser_spot.items():
        paths, tumour = {}, None
        for controller, v in controllers.items():
            for mode, path in (
                ("known", v.series_file),
                ("predicted", v.predicted.series_file if v.predicted else None),
            ):
                if _exists(path):
                    paths[f"{controller} {mode}"] = json.loads(Path(path).read_text(encoding="utf-8"))
            tumour = tumour or v.tumour_point_tissue_mm
        if paths:
            fig, _ = plot_spot_paths(paths, (tumour or [0.0, 0.0, 0.0])[1:])
            fig.suptitle(
                f"laser spot on the tissue face and its error, {design} (solid: known, dashed: predicted)"
            )
            written[f"laser_spot_{design}"] = save_png(fig, folder / f"laser_spot_{design}.png")
    # a picture of the manipulator and the laser spot
    if default and render:
        written.update(_manipulator_picture(results, default, folder))
    return written


def _manipulator_picture(results: ReproduceResults, design: str, folder: Path) -> dict[str, Path]:
    from ssmpc.testbed import TestbedPlant
    from ssmpc.testbed.render import render_png

    sources = results.section("config").get("designs", [design])
    source = next((s for s in sources if Path(s).stem == design or s == design), design)
    try:
        plant = TestbedPlant(source, seed=0)
        plant.reset(seed=0)
        path = render_png(plant, folder / "manipulator.png")
    except Exception:  # rendering is optional: the report says the picture is missing
        return {}
    return {"manipulator": path}


# --------------------------------------------------------------------------- discussion
def discussion(results: ReproduceResults | Mapping[str, Any]) -> list[str]:
    """Paragraphs that state, from the numbers, where the results agree with the paper and where not."""
    results = as_results(results)
    overall = results.overall
    paragraphs = []
    paper_figures = results.section("config").get("paper", {})
    default = paper_figures.get("default_design")
    quick = bool(results.section("config").get("protocol_quick"))
    if quick:
        paragraphs.append(
            "This is a --quick run (CI-sized datasets, one design, one reference, short runs, a two-point "
            "tuning grid): its numbers check that the pipeline works and are not a reproduction of the paper."
        )
    for design, controllers in overall.items():
        ranked = sorted(controllers, key=lambda c: _finite(controllers[c].mean_error_mm))
        if not ranked:
            continue
        figures = ", ".join(f"{c} {fmt(controllers[c].mean_error_mm)} mm" for c in ranked)
        text = f"On {design} the mean tracking errors rank {figures}."
        ssm = controllers["SSM-MPC"].mean_error_mm if "SSM-MPC" in controllers else None
        if ssm is not None and len(ranked) > 1:
            if ranked[0] == "SSM-MPC":
                runner = ranked[1]
                gain = 1 - _finite(ssm) / _finite(controllers[runner].mean_error_mm)
                text += (
                    f" SSM-MPC is best, {100 * gain:.0f}% below {runner} (the paper: 25% below LK-MPC on "
                    "its default design)."
                )
            else:
                best = ranked[0]
                ratio = _finite(ssm) / _finite(controllers[best].mean_error_mm)
                text += (
                    f" SSM-MPC does not win here: its error is {ratio:.2f} times {best}'s, unlike the paper."
                )
        if design == default and paper_figures.get("mean_error_mm"):
            paper = paper_figures["mean_error_mm"]
            text += (
                " The paper reports "
                + ", ".join(f"{c} {v:.2f} mm" for c, v in paper.items())
                + " on the real robot."
            )
            if ssm is not None:
                verdict = "meets" if _finite(ssm) <= 0.20 else "misses"
                text += f" SSM-MPC {verdict} the 0.20 mm goal ({fmt(ssm)} mm)."
        elif ssm is not None:
            verdict = "meets" if _finite(ssm) <= 0.30 else "misses"
            text += (
                f" The paper reports 0.40 mm for SSM-MPC on its other designs; here SSM-MPC {verdict} the "
                f"0.30 mm goal ({fmt(ssm)} mm)."
            )
        for controller, v in controllers.items():
            worst, median = v.worst_error_mm, v.median_error_mm
            if worst is not None and median is not None and _finite(worst) > 3 * _finite(median):
                text += (
                    f" {controller}'s mean is dominated by {v.worst_reference} ({fmt(worst)} mm; median "
                    f"over the references {fmt(median)} mm)."
                )
        cc = controllers["CC-MPC"].mean_error_mm if "CC-MPC" in controllers else None
        if cc is not None and ssm is not None and _finite(cc) > 2 * _finite(ssm):
            text += (
                " CC-MPC is far behind, as in the paper: the constant-curvature arc cannot represent the "
                "gravity sag and twist of the simulated body."
            )
        paragraphs.append(text)
    for design, kinds in results.prediction.items():
        ranked = sorted(kinds, key=lambda k: _finite(kinds[k].mean_error_mm))
        if not ranked:
            continue
        text = (
            "Open-loop prediction of held-out forced runs (another seed): "
            + ", ".join(f"{k} {fmt(kinds[k].mean_error_mm)} mm" for k in ranked)
            + f" on {design}."
        )
        track_rank = sorted(
            overall.get(design, {}), key=lambda c: _finite(overall[design][c].mean_error_mm)
        )
        pred_rank = [kinds[k].controller if kinds[k].controller is not None else k for k in ranked]
        if track_rank and pred_rank and track_rank[0] != pred_rank[0]:
            text += (
                f" The best predictor ({pred_rank[0]}'s model) is not the best tracker ({track_rank[0]}): "
                "in closed loop the feedback, the dead-time compensation and the tuning matter as much as "
                "the open-loop accuracy."
            )
        elif track_rank and pred_rank:
            text += f" The best predictor also tracks best ({track_rank[0]})."
        paragraphs.append(text)
    for design, spots in results.laser_spot.items():
        if not spots:
            continue
        first = next(iter(spots.values()))
        base = _finite(first.uncompensated_mean_error_mm)
        best = min(spots, key=lambda c: _finite(spots[c].mean_error_mm))
        better = [c for c, v in spots.items() if _finite(v.mean_error_mm) < base]
        cost = first.cost if first.cost is not None else "tip"
        text = (
            f"Laser-spot task on {design} (tumour point on tissue moved by the Stewart platform, respiration "
            f"+ heartbeat; MPC cost '{cost}'): the spot stays {fmt(base)} mm from the tumour on average "
            "without compensation; with the tumour motion known "
            + ", ".join(f"{c} {fmt(v.mean_error_mm)} mm" for c, v in spots.items())
            + f"; best {best}."
        )
        predicted = {c: v.predicted.mean_error_mm for c, v in spots.items() if v.predicted}
        if predicted:
            best_predicted = min(predicted, key=lambda c: _finite(predicted[c]))
            text += (
                " Predicted from the tissue coil (no look-ahead): "
                + ", ".join(f"{c} {fmt(m)} mm" for c, m in predicted.items())
                + f"; best {best_predicted}."
            )
            worse_predicted = sorted(c for c, m in predicted.items() if not _finite(m) < base)
            if worse_predicted:
                text += f" Worse than no compensation with predicted motion: {', '.join(worse_predicted)}."
        if len(better) < len(spots):
            worse = sorted(set(spots) - set(better))
            text += (
                f" {' and '.join(worse)} {'does' if len(worse) == 1 else 'do'} worse than no compensation "
                "at all on this task."
            )
        paragraphs.append(text)
    if results.timing:
        text = (
            "MPC step times (median over every closed-loop step): "
            + ", ".join(
                f"{c} {fmt(v.solve_ms_median, 2)} ms (p99 {fmt(v.solve_ms_p99, 2)} ms, "
                f"{v.deadline_misses} of {v.steps} steps over the "
                f"{fmt(v.deadline_ms, 0)} ms tracker period)"
                for c, v in results.timing.items()
            )
            + "."
        )
        paragraphs.append(text)
    paragraphs.append(
        "All of this is the MuJoCo testbed, not the paper's robot: the designs, the tracker noise and "
        "latency and the tumour motion are simulated, so agreement or disagreement with the paper's "
        "millimetres says how well the testbed and the reimplementation match it, not whether the "
        "paper's hardware results hold."
    )
    return paragraphs


def _finite(value: Any) -> float:
    return float(value) if isinstance(value, int | float) and math.isfinite(value) else math.inf


# --------------------------------------------------------------------------- blocks
def report_blocks(
    results: ReproduceResults | Mapping[str, Any], figures: Mapping[str, Path], out_dir: Path
) -> list[Block]:
    """The report as blocks: ("h1"|"h2"|"p", text), ("table", header, rows), ("img", rel, caption)."""
    results = as_results(results)
    blocks: list[Block] = [("h1", "ssmpc reproduce: motion compensation with SSM-, LK- and CC-MPC")]
    config = results.section("config")
    software = results.section("software")
    run = results.section("run")
    blocks.append(
        (
            "p",
            (
                f"Designs {', '.join(config.get('designs', []))}; "
                f"references {', '.join(config.get('references', []))}; seed {config.get('seed')}; "
                f"{'quick' if config.get('protocol_quick') else 'full'} protocols. "
                f"Wall time {fmt(results.wall_time_s, 1)} s with "
                f"{run.get('jobs', 1)} job(s) "
                f"({len(run.get('tasks_skipped', []))} task(s) taken from the cache). "
                "Software: " + ", ".join(f"{k} {v}" for k, v in software.items() if k != "platform") + "."
            ),
        )
    )

    def img(name: str, caption: str) -> None:
        if name in figures:
            blocks.append(("img", figures[name].relative_to(out_dir).as_posix(), caption))

    blocks.append(("h2", "Comparison table"))
    rows = []
    for design, controllers in results.overall.items():
        for controller, v in controllers.items():
            spot = results.laser_spot.get(design, {}).get(controller)
            rows.append(
                [
                    design,
                    controller,
                    fmt(v.mean_error_mm),
                    fmt(v.paper_mean_error_mm, 2),
                    fmt(v.p95_error_mm),
                    fmt(v.solve_ms_median, 2),
                    fmt(spot.mean_error_mm if spot else None),
                ]
            )
    blocks.append(
        (
            "table",
            [
                "design",
                "controller",
                "mean error (mm)",
                "paper (mm)",
                "p95 (mm)",
                "solve median (ms)",
                "laser spot (mm)",
            ],
            rows,
        )
    )
    blocks.append(
        (
            "p",
            "Mean and p95: true tip against the reference after the first period, averaged over "
            "the references. Paper: 0.27 / 0.36 / 0.58 mm (SSM / LK / CC-MPC, default design) and 0.40 mm "
            "(SSM-MPC, other designs).",
        )
    )
    img("comparison", "Mean tracking error per design and controller; whiskers to the p95; x: the paper.")
    if results.seeds is not None:
        blocks.extend(seed_blocks(results.seeds))
    if results.ablation is not None:
        blocks.extend(ablation_blocks(results.ablation))
    blocks.append(("h2", "Goals"))
    blocks.append(
        (
            "table",
            ["goal", "measured (mm)", "met"],
            [[g.goal, fmt(g.measured_mm), "yes" if g.met else "no"] for g in results.goals],
        )
    )
    blocks.append(("h2", "Discussion"))
    blocks.extend(("p", text) for text in discussion(results))
    blocks.append(("h2", "Fig. 3 equivalents"))
    img("fig3_tracking", "Tracking per controller (true tip, y-z plane) on the default design.")
    img("tracking_error", "True-tip error over time per controller.")
    img(
        "fig3_prediction",
        "Open-loop prediction of a held-out forced run from identical initial samples and inputs.",
    )
    blocks.append(("h2", "Fig. 4 equivalents"))
    for name in figures:
        if name.startswith("fig4_"):
            img(name, f"Learned submanifold and SSM-MPC tracking, {name[5:]}.")
    blocks.append(("h2", "The manipulator and the laser spot"))
    img("manipulator", "The simulated manipulator at rest, the tissue and the laser beam (green).")
    img("laser_spot", "Spot-to-tumour error with the tissue moved by the Stewart platform.")
    for name in sorted(n for n in figures if n.startswith("laser_spot_")):
        img(
            name,
            f"Laser spot path in the tissue frame and spot error over time, {name[len('laser_spot_') :]}.",
        )
    if "manipulator" not in figures:
        blocks.append(("p", "The manipulator picture could not be rendered on this machine."))
    blocks.append(("h2", "Per-reference tracking"))
    rows = []
    for design, by_controller in results.tracking.items():
        for controller, refs in by_controller.items():
            for ref, row in refs.items():
                rows.append(
                    [
                        design,
                        controller,
                        ref,
                        fmt(row.mean_error_mm),
                        fmt(row.p95_error_mm),
                        fmt(row.measured_mean_error_mm),
                        fmt(row.solve_ms_median, 2),
                    ]
                )
    blocks.append(
        (
            "table",
            [
                "design",
                "controller",
                "reference",
                "mean (mm)",
                "p95 (mm)",
                "measured mean (mm)",
                "solve median (ms)",
            ],
            rows,
        )
    )
    blocks.append(("h2", "Open-loop prediction (held-out runs)"))
    rows = [
        [d, k, fmt(p.mean_error_mm), fmt(p.rmse_mm), fmt(p.nmte_percent, 2)]
        for d, kinds in results.prediction.items()
        for k, p in kinds.items()
    ]
    blocks.append(("table", ["design", "model", "mean error (mm)", "rmse (mm)", "NMTE (%)"], rows))
    blocks.append(("h2", "Laser-spot task"))
    rows = [
        [
            d,
            c,
            s.cost if s.cost is not None else "tip",
            fmt(s.mean_error_mm),
            fmt(s.p95_error_mm),
            fmt(s.predicted.mean_error_mm if s.predicted else None),
            fmt(s.predicted.p95_error_mm if s.predicted else None),
            fmt(s.uncompensated_mean_error_mm),
            fmt(s.uncompensated_p95_error_mm),
            fmt(s.solve_ms_median, 2),
            fmt(s.solve_ms_p99, 2),
            f"{s.hit_fraction:.2f}",
        ]
        for d, cs in results.laser_spot.items()
        for c, s in cs.items()
    ]
    blocks.append(
        (
            "table",
            [
                "design",
                "controller",
                "cost",
                "known: mean (mm)",
                "known: p95 (mm)",
                "predicted: mean (mm)",
                "predicted: p95 (mm)",
                "no compensation: mean (mm)",
                "no compensation: p95 (mm)",
                "step median (ms)",
                "step p99 (ms)",
                "hit fraction",
            ],
            rows,
        )
    )
    blocks.append(("h2", "MPC step time"))
    rows = [
        [
            c,
            fmt(t.solve_ms_median, 2),
            fmt(t.solve_ms_p99, 2),
            str(t.deadline_misses),
            str(t.steps),
        ]
        for c, t in results.timing.items()
    ]
    blocks.append(("table", ["controller", "median (ms)", "p99 (ms)", "deadline misses", "steps"], rows))
    return blocks


def render_markdown(blocks: Sequence[Block]) -> str:
    lines: list[str] = []
    for block in blocks:
        kind = block[0]
        if kind == "h1":
            lines += [f"# {block[1]}", ""]
        elif kind == "h2":
            lines += [f"## {block[1]}", ""]
        elif kind == "p":
            lines += [block[1], ""]
        elif kind == "table":
            header, rows = block[1], block[2]
            lines.append("| " + " | ".join(header) + " |")
            lines.append("|" + "|".join("---" for _ in header) + "|")
            lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
            lines.append("")
        elif kind == "img":
            lines += [f"![{block[2]}]({block[1]})", "", f"*{block[2]}*", ""]
    return "\n".join(lines)


def render_html(blocks: Sequence[Block]) -> str:
    e = html.escape
    body: list[str] = []
    title = next((b[1] for b in blocks if b[0] == "h1"), "ssmpc report")
    for block in blocks:
        kind = block[0]
        if kind in ("h1", "h2"):
            body.append(f"<{kind}>{e(block[1])}</{kind}>")
        elif kind == "p":
            body.append(f"<p>{e(block[1])}</p>")
        elif kind == "table":
            head = "".join(f"<th>{e(h)}</th>" for h in block[1])
            rows = "".join(
                "<tr>" + "".join(f"<td>{e(str(c))}</td>" for c in row) + "</tr>" for row in block[2]
            )
            body.append(f"<table><thead><tr>{head}</tr></thead><tbody>{rows}</tbody></table>")
        elif kind == "img":
            body.append(
                f'<figure><img src="{e(block[1])}" alt="{e(block[2])}"><figcaption>{e(block[2])}'
                "</figcaption></figure>"
            )
    style = (
        "body{font-family:sans-serif;max-width:70em;margin:2em auto;padding:0 1em;line-height:1.4}"
        "table{border-collapse:collapse;margin:1em 0}td,th{border:1px solid #bbb;padding:.25em .6em;"
        "text-align:left}th{background:#eee}img{max-width:100%}figcaption{font-style:italic;color:#444}"
    )
    return (
        f'<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8"><title>{e(title)}</title>'
        f"<style>{style}</style></head><body>\n" + "\n".join(body) + "\n</body></html>\n"
    )


def write_report(
    results: ReproduceResults | Mapping[str, Any], out_dir: str | os.PathLike[str], render: bool = True
) -> dict[str, Path]:
    """Write DIR/figures/*.png, DIR/report.md and DIR/report.html; returns ``{name: path}``.

    ``results``: a :class:`~ssmpc.report.records.ReproduceResults` (a mapping, results.json's
    content, is parsed first). ``render=False`` leaves out the MuJoCo picture of the manipulator
    (it needs offscreen GL).
    """
    results = as_results(results)
    out = Path(out_dir)
    figures = write_figures(results, out, render=render)
    blocks = report_blocks(results, figures, out)
    paths = {"markdown": out / "report.md", "html": out / "report.html"}
    for key, text in (("markdown", render_markdown(blocks)), ("html", render_html(blocks))):
        with atomic_path(paths[key]) as tmp:
            tmp.write_text(text, encoding="utf-8")
        paths[key].chmod(0o644)
    return {**paths, **{f"figure:{k}": v for k, v in figures.items()}}
