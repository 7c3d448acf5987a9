"""The report's inputs, read and checked before anything is drawn: :class:`ReportInputs`.

Run folders (required) and the optional artifacts: a LASA benchmark JSON (``--lasa``, or among
``--bench``), other ``bench/1`` JSONs, the SEDS model (``seds/1``) with its demos, the box
envelope (``envelope/1``) with the point cloud it was fitted to. Every file is validated here, so
that a bad input fails before the page is built (one :class:`~pipeline.errors.PipelineError`
naming the file).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from pipeline.artifacts import check_schema, load_json
from pipeline.errors import ConfigError, DataError
from pipeline.geometry.clouds import read_cloud
from pipeline.geometry.superquadric import Superquadric
from pipeline.ingest.demos import load_demos
from pipeline.report.config import ReportConfig
from pipeline.report.hooks import SimHooks
from pipeline.report.metrics import ModeRun, discover_runs
from pipeline.seds.model import SedsModel

if TYPE_CHECKING:  # defined with the stage's entry point, which imports this module
    from pipeline.report.commands import ReportOptions

__all__ = ["ReportInputs", "bench_metrics", "envelope_metrics", "lasa_metrics", "read_inputs", "seds_metrics"]


# --------------------------------------------------------------------------- optional inputs


def _load_lasa(path: Path) -> dict[str, Any]:
    obj = load_json(path, "bench")
    if obj.get("benchmark") != "lasa" or not isinstance(obj.get("summary"), Mapping):
        raise DataError(f"{path}: not a LASA benchmark JSON (expected 'benchmark': 'lasa' and a 'summary')")
    return obj


def lasa_metrics(obj: Mapping[str, Any]) -> dict[str, Any]:
    """The report's ``lasa`` figures from a ``pipeline bench lasa -o`` JSON."""
    summary = obj["summary"]
    per: dict[str, Any] = {}
    for r in obj.get("shapes", []):
        if not isinstance(r, Mapping) or "shape" not in r:
            continue
        o = r.get("ours", {})
        if not isinstance(o, Mapping) or "error" in o:
            per[str(r["shape"])] = {"error": str(o.get("error")) if isinstance(o, Mapping) else "missing"}
            continue
        per[str(r["shape"])] = {
            "K": o.get("K"),
            "fit_time": o.get("fit_time"),
            "certified": o.get("certified"),
            **{
                f"{split}_{m}": o.get(split, {}).get(m)
                for split in ("train", "test")
                for m in ("rmse", "edot", "dtwd")
            },
        }
    return {
        "shapes": list(per),
        "units": obj.get("units", "mm"),
        "ours": dict(summary.get("ours", {})),
        "baseline": dict(summary.get("baseline", {})),
        "published": obj.get("published", {}),
        "per_shape": per,
    }


def bench_metrics(path: Path) -> tuple[str, dict[str, Any]]:
    """``(name, figures)`` of a ``bench/1`` JSON other than LASA: its top-level numeric figures.

    The name is ``params.bench`` (``control``, ``campaign``, ...) or the file stem.
    """
    obj = load_json(path, "bench")
    params = obj.get("params")
    params = params if isinstance(params, Mapping) else {}
    name = str(params.get("bench") or obj.get("benchmark") or path.stem)
    figs = {
        k: v
        for k, v in obj.items()
        if k not in ("schema", "created", "version", "params", "inputs")
        and isinstance(v, int | float)
        and not isinstance(v, bool)
    }
    if not figs:
        raise DataError(f"{path}: no numeric figures at the top level of this benchmark JSON")
    return name, figs


def _load_model(path: Path) -> dict[str, Any]:
    obj = load_json(path, "seds")
    model = SedsModel.from_json(obj, where=str(path))  # validates shapes and finiteness
    cert = model.certificate()
    obj["_certificate"] = {"max_eig": cert.max_eig, "f_at_attractor": cert.f_at_attractor, "ok": cert.ok}
    return obj


def _fit_time(obj: Mapping[str, Any]) -> float | None:
    for key in ("fit_time", "fit_time_s"):
        v = obj.get(key)
        if isinstance(v, int | float) and not isinstance(v, bool):
            return float(v)
    for key in ("fit", "report", "timings"):
        v = obj.get(key)
        if isinstance(v, Mapping):
            for k2 in ("time_s", "total", "fit_time", "total_s"):
                if isinstance(v.get(k2), int | float):
                    return float(v[k2])
            if key == "timings" and v and all(isinstance(x, int | float) for x in v.values()):
                return float(sum(v.values()))
    return None


def seds_metrics(obj: Mapping[str, Any]) -> dict[str, Any]:
    cert = obj["_certificate"]
    out = {
        "dim": int(obj["dim"]),
        "components": len(obj["priors"]),
        "attractor": list(obj["attractor"]),
        "units": obj.get("units", "m"),
        "max_eig": cert["max_eig"],
        "f_at_attractor": cert["f_at_attractor"],
        "certified": bool(cert["ok"]),
    }
    ft = _fit_time(obj)
    if ft is not None:
        out["fit_time_s"] = ft
    return out


def _load_cloud(source: str) -> tuple[np.ndarray, str]:
    cloud = read_cloud(source)
    if cloud.points.ndim != 2 or cloud.points.shape[1] != 3:
        raise DataError(f"{source}: the envelope plot needs a 3D cloud, got shape {cloud.points.shape}")
    return cloud.points, cloud.frame


def envelope_metrics(shape: Superquadric, obj: Mapping[str, Any], cloud: np.ndarray | None) -> dict[str, Any]:
    out: dict[str, Any] = {
        "kind": shape.kind,
        "half_axes": list(shape.half_axes),
        "powers": list(shape.powers or ()),
        "volume": shape.volume(),
        "frame": shape.frame,
    }
    for key in ("n_points", "max_gamma", "fit_time", "fit_time_s", "volume_ratio"):
        v = obj.get(key)
        if isinstance(v, int | float) and not isinstance(v, bool):
            out[f"fitted_{key}"] = v
    if cloud is not None:
        g = shape.gamma(cloud)
        out["cloud_points"] = int(cloud.shape[0])
        out["cloud_inside_fraction"] = float(np.mean(g <= 1.0 + 1e-9))
        out["cloud_max_gamma"] = float(np.max(g))
    return out


# --------------------------------------------------------------------------- all inputs


@dataclass(frozen=True)
class ReportInputs:
    """Everything a report draws, read and checked.

    ``runs``: the mode runs; ``lasa`` / ``model`` / ``demos`` / ``shape`` / ``cloud``: the paths
    given (``model`` and ``shape`` default to those the runs used, see :func:`run_input`; None:
    none) and what was read from them; ``model_from`` / ``shape_from``: where the model and the
    envelope came from (``--model``, the run's run.json, the embedded default), or why there is
    none; ``model_obj``: the ``seds/1`` JSON with its stability certificate under
    ``_certificate``; ``demos_list``: (N_i, d) positions per demo [m]; ``shape_sq``: the
    envelope; ``cloud_pts``: (N, 3) [m] in frame ``cloud_frame``; ``bench_figs``: figures per benchmark name (LASA apart); ``extra_metrics``: the ``(name,
    figures, is_lasa)`` the benchmarks add to metrics.json, in the order given; ``sources``: every input
    path, in the order the page lists them; ``hooks``: the simulation's scene builder and
    envelope mapping (None: keyframes and the simulation's envelope mapping are left out).
    """

    runs: list[ModeRun]
    cfg: ReportConfig
    lasa: Path | None = None
    lasa_obj: dict[str, Any] | None = None
    model: Path | None = None
    model_obj: dict[str, Any] | None = None
    demos: Path | None = None
    demos_list: list[np.ndarray] | None = None
    shape: Path | None = None
    shape_obj: dict[str, Any] | None = None
    shape_sq: Superquadric | None = None
    cloud: str | None = None
    cloud_pts: np.ndarray | None = None
    cloud_frame: str | None = None
    bench_figs: dict[str, dict[str, Any]] | None = None
    extra_metrics: tuple[tuple[str, dict[str, Any], bool], ...] = ()
    sources: tuple[str, ...] = ()
    hooks: SimHooks | None = None
    model_from: str = ""
    shape_from: str = ""


def _read_benches(
    bench: list[Path], lasa: Path | None, lasa_obj: dict[str, Any] | None
) -> tuple[
    Path | None, dict[str, Any] | None, dict[str, dict[str, Any]], list[tuple[str, dict[str, Any], bool]]
]:
    """The ``--bench`` JSONs: a LASA one stands for ``--lasa``; the others' top-level figures."""
    figs: dict[str, dict[str, Any]] = {}
    extra: list[tuple[str, dict[str, Any], bool]] = []
    for bp in bench:
        bp = Path(bp)
        obj = load_json(bp, "bench")
        if obj.get("benchmark") == "lasa":
            if lasa_obj is not None:
                raise ConfigError(f"{bp}: a second LASA benchmark (give one with --lasa or --bench)")
            lasa_obj, lasa = _load_lasa(bp), bp
            extra.append(("lasa", lasa_metrics(lasa_obj), True))
        else:
            name, values = bench_metrics(bp)
            if name in figs:
                raise ConfigError(f"{bp}: benchmark {name!r} given twice")
            figs[name] = values
            extra.append((name, values, False))
    return lasa, lasa_obj, figs, extra


def run_input(runs: list[ModeRun], key: str, hooks: SimHooks | None) -> tuple[Path | None, str]:
    """The input file ``key`` (``"model"`` or ``"shape"``) the runs used, and where it came from.

    The first run's ``run.json`` names it; a name that is not a file here but is the embedded
    default of another install (``.../pipeline/sim/assets/NAME``) stands for this install's
    (``hooks.default_inputs``); runs without a name used the embedded default. Returns
    ``(None, why)`` when the file cannot be found.
    """
    names = list(dict.fromkeys(r.run_info[key] for r in runs if isinstance(r.run_info.get(key), str)))
    default = (hooks.default_inputs.get(key) if hooks is not None else None) or None
    more = f"; the runs used {len(names)} different files, the first is shown" if len(names) > 1 else ""
    if not names:
        if default and Path(default).is_file():
            return Path(default), "the embedded default (the runs name none)"
        return None, "the runs' run.json names none"
    first = Path(names[0])
    embedded = default is not None and first.name == Path(default).name
    embedded = embedded and first.parent.parts[-3:] == ("pipeline", "sim", "assets")
    if first.is_file():
        return first, (
            "the embedded default, named by the run's run.json" if embedded else "the run's run.json"
        ) + more
    if embedded and default is not None:
        return Path(default), f"the embedded default (run.json names {first}){more}"
    return None, f"run.json names {first}, which is not found here"


def read_inputs(
    runs: list[Path], options: ReportOptions, *, cfg: ReportConfig, hooks: SimHooks | None = None
) -> ReportInputs:
    """Read and check every input of a report (run folders first, then the files ``options`` name)."""
    lasa, model, demos, shape, cloud = (
        options.lasa,
        options.model,
        options.demos,
        options.shape,
        options.cloud,
    )
    bench = list(options.bench)
    mode_runs = discover_runs(runs)
    lasa_obj = _load_lasa(lasa) if lasa else None
    model_from = "--model"
    if model is None:
        model, model_from = run_input(mode_runs, "model", hooks)
    model_obj = _load_model(model) if model else None
    demos_list = None
    if demos:
        d = load_demos(demos)
        demos_list = [x for _, x, _ in d.split()]
        if model_obj and d.dim != int(model_obj["dim"]):
            raise DataError(f"{demos}: demos have dimension {d.dim}, the model {model_obj['dim']}")
    shape_from = "--shape"
    if shape is None:
        shape, shape_from = run_input(mode_runs, "shape", hooks)
    shape_obj = load_json(shape, "envelope") if shape and shape_from == "--shape" else None
    if shape and shape_obj is None:  # the run's: checked as the simulation does (schema when it has one)
        shape_obj = load_json(shape)
        if "schema" in shape_obj:
            check_schema(shape_obj, "envelope", shape)
    shape_sq = Superquadric.from_json(shape_obj, where=str(shape)) if shape_obj else None
    cloud_pts, cloud_frame = _load_cloud(cloud) if cloud else (None, None)
    if cloud_pts is not None and shape_sq is None:
        raise ConfigError(
            f"--cloud needs --shape, the envelope to draw it against (none from the runs: {shape_from})"
        )
    extra: list[tuple[str, dict[str, Any], bool]] = (
        [("lasa", lasa_metrics(lasa_obj), True)] if lasa_obj else []
    )
    sources = [str(r.path) for r in mode_runs] + ([str(lasa)] if lasa_obj else [])
    lasa, lasa_obj, bench_figs, more = _read_benches(bench, lasa, lasa_obj)
    extra += more
    sources += [str(Path(bp)) for bp in bench]
    sources += [str(model)] if model_obj else []
    sources += [str(shape)] if shape_sq is not None and shape_obj is not None else []
    sources += [str(demos)] if demos else []
    sources += [str(cloud)] if cloud else []
    return ReportInputs(
        runs=mode_runs,
        cfg=cfg,
        lasa=lasa,
        lasa_obj=lasa_obj,
        model=model,
        model_obj=model_obj,
        demos=demos,
        demos_list=demos_list,
        shape=shape,
        shape_obj=shape_obj,
        shape_sq=shape_sq,
        cloud=cloud,
        cloud_pts=cloud_pts,
        cloud_frame=cloud_frame,
        bench_figs=bench_figs,
        extra_metrics=tuple(extra),
        sources=tuple(sources),
        hooks=hooks,
        model_from=model_from,
        shape_from=shape_from,
    )
