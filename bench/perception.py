"""Perception benchmark: per-frame latency of decode + detect + geometry, against the bare model, on one core.

For each 640x480 JPEG frame (real street photos from registry packages, resized), in one run and interleaved
so that both see the same machine state:

- ``pipeline``: ``PerceptionCore.process(jpeg_bytes)``: decode, resize, onnxruntime, head decoding, NMS,
  class mapping, traffic-light colour, ground-plane geometry;
- ``bare_model``: ``session.run`` alone on the already-preprocessed input tensor (the issue's baseline);
- ``bare_bound``: the same network call the pipeline makes (an IOBinding into preallocated output buffers,
  which skips onnxruntime's output allocation and copy), for reference: the overhead against it is the cost
  of everything around the network;
- ``async``: ``await PerceptionCore.detect(jpeg_bytes)`` (the pipeline plus the thread-pool hop).

The process is pinned to one core (where the OS allows) and onnxruntime gets one intra-op thread. Targets:
median pipeline <= 30 ms (issue 4), and pipeline median <= 1.10 x bare-model median (issue 18). Writes
``perception.json`` and ``perception.md`` to ``out_dir``. Run: ``python -m bench.perception [out_dir]``.
"""

from __future__ import annotations

import asyncio
import io
import json
import os
import statistics
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import onnxruntime as ort  # type: ignore[import-untyped]
import PIL
import simplejpeg
from PIL import Image

from bench import common
from services.perception import PerceptionCore, PerceptionSettings
from services.perception.centernet import CenterNetDetector
from services.perception.models import ensure_centernet
from services.perception.samples import SampleUnavailable, sample_image

FRAME_SIZE = (640, 480)
TARGET_MEDIAN_MS = 30.0
TARGET_OVERHEAD = 0.10  # issue #18 (issue #4 asked for 15%)


def frames() -> list[tuple[str, bytes]]:
    """640x480 JPEGs of the sample photos (the portrait one centre-cropped to 4:3), else a synthetic one."""
    out = []
    for name in ("dog.jpg", "bus.jpg"):
        try:
            image = Image.open(sample_image(name)).convert("RGB")
        except SampleUnavailable:
            continue
        w, h = image.size
        crop_h = min(h, round(w * 3 / 4))
        top = (h - crop_h) // 2
        image = image.crop((0, top, w, top + crop_h)).resize(FRAME_SIZE, Image.Resampling.BILINEAR)
        out.append((name, _jpeg(image)))
    if not out:
        noise = np.random.default_rng(0).integers(0, 255, (FRAME_SIZE[1], FRAME_SIZE[0], 3), dtype=np.uint8)
        out.append(("synthetic noise", _jpeg(Image.fromarray(noise))))
    return out


def _jpeg(image: Image.Image) -> bytes:
    buf = io.BytesIO()
    image.save(buf, format="JPEG", quality=90)
    return buf.getvalue()


def _stats(samples: list[float]) -> dict[str, float]:
    ordered = sorted(samples)
    p99 = ordered[min(len(ordered) - 1, int(round(0.99 * (len(ordered) - 1))))]
    return {
        "median": statistics.median(ordered),
        "p99": p99,
        "mean": statistics.fmean(ordered),
        "min": ordered[0],
        "n": len(ordered),
    }


def machine() -> dict[str, Any]:
    """The shared machine description plus the versions this benchmark depends on."""
    return {
        **common.machine(),
        "onnxruntime": ort.__version__,
        "numpy": np.__version__,
        "pillow": PIL.__version__,
        "simplejpeg": simplejpeg.__version__,
    }


def _pin_to_one_core() -> int | None:
    """Pin this process to one core; returns it (None where affinity is not available)."""
    if not hasattr(os, "sched_setaffinity"):
        return None
    core = max(os.sched_getaffinity(0))
    os.sched_setaffinity(0, {core})
    return core


def run(out_dir: Path, *, iterations: int = 200, warmup: int = 10) -> dict[str, Any]:
    """Measure, write ``perception.json`` + ``perception.md`` under ``out_dir``, return the results."""
    out_dir.mkdir(parents=True, exist_ok=True)
    previous_affinity = os.sched_getaffinity(0) if hasattr(os, "sched_getaffinity") else None
    pinned = _pin_to_one_core()
    try:
        results = _measure(iterations, warmup)
    finally:
        if previous_affinity is not None:
            os.sched_setaffinity(0, previous_affinity)
    results["machine"] = {**machine(), "pinned_core": pinned}
    (out_dir / "perception.json").write_text(json.dumps(results, indent=2) + "\n")
    (out_dir / "perception.md").write_text(_markdown(results))
    return results


def _measure(iterations: int, warmup: int) -> dict[str, Any]:
    model_path = ensure_centernet()
    settings = PerceptionSettings(model_path=model_path, threads=1, workers=1)
    detector = CenterNetDetector(model_path, input_size=settings.input_size, threads=settings.threads)
    core = PerceptionCore(settings, detector=detector)
    inputs = frames()
    tensors = [
        detector.preprocess(np.asarray(Image.open(io.BytesIO(data)).convert("RGB"))) for _, data in inputs
    ]
    session, input_name = detector.session, detector.session.get_inputs()[0].name

    pipeline: list[float] = []
    bare: list[float] = []
    bound: list[float] = []
    stages: dict[str, list[float]] = {"decode": [], "detect": [], "scene": []}
    entity_counts = []
    for i in range(warmup + iterations):
        k = i % len(inputs)
        t0 = time.perf_counter()
        result = core.process(inputs[k][1])
        t1 = time.perf_counter()
        session.run(None, {input_name: tensors[k]})
        t2 = time.perf_counter()
        detector._run_bound(tensors[k])
        t3 = time.perf_counter()
        if i >= warmup:
            pipeline.append((t1 - t0) * 1e3)
            bare.append((t2 - t1) * 1e3)
            bound.append((t3 - t2) * 1e3)
            for stage in stages:
                stages[stage].append(result.timings_ms[stage])
            entity_counts.append(len(result.entities))

    async def through_the_loop() -> list[float]:
        samples = []
        for i in range(max(iterations // 4, 10)):
            t0 = time.perf_counter()
            await core.detect(inputs[i % len(inputs)][1])
            samples.append((time.perf_counter() - t0) * 1e3)
        await core.close()
        return samples

    async_samples = asyncio.run(through_the_loop())
    pipeline_stats, bare_stats, bound_stats = _stats(pipeline), _stats(bare), _stats(bound)
    overhead = pipeline_stats["median"] / bare_stats["median"] - 1.0
    return {
        "frame": {"size": list(FRAME_SIZE), "format": "JPEG q90", "sources": [name for name, _ in inputs]},
        "model": detector.name,
        "settings": {"threads": settings.threads, "input_size": list(settings.input_size)},
        "iterations": iterations,
        "mean_entities_per_frame": statistics.fmean(entity_counts),
        "pipeline_ms": pipeline_stats,
        "bare_model_ms": bare_stats,
        "bare_bound_ms": bound_stats,
        "async_ms": _stats(async_samples),
        "stage_median_ms": {stage: statistics.median(values) for stage, values in stages.items()},
        "overhead": overhead,
        "overhead_vs_bound": pipeline_stats["median"] / bound_stats["median"] - 1.0,
        "targets": {
            "median_ms_max": TARGET_MEDIAN_MS,
            "overhead_max": TARGET_OVERHEAD,
            "median_met": pipeline_stats["median"] <= TARGET_MEDIAN_MS,
            "overhead_met": overhead <= TARGET_OVERHEAD,
        },
    }


def _markdown(r: dict[str, Any]) -> str:
    m, p, b, a = r["machine"], r["pipeline_ms"], r["bare_model_ms"], r["async_ms"]
    bb = r["bare_bound_ms"]
    t = r["targets"]
    stages = ", ".join(f"{k} {v:.2f} ms" for k, v in r["stage_median_ms"].items())
    ok = {True: "met", False: "MISSED"}
    frame = r["frame"]
    size = f"{frame['size'][0]}x{frame['size'][1]} {frame['format']} ({', '.join(frame['sources'])})"
    return f"""# Perception benchmark

{r["model"]}, one onnxruntime thread, process pinned to core {m["pinned_core"]}; {r["iterations"]} frames
of {size}, {r["mean_entities_per_frame"]:.1f} entities per frame on average.

| measure | median ms | p99 ms | mean ms |
|---|---:|---:|---:|
| pipeline (decode + detect + geometry) | {p["median"]:.2f} | {p["p99"]:.2f} | {p["mean"]:.2f} |
| bare model (`session.run`) | {b["median"]:.2f} | {b["p99"]:.2f} | {b["mean"]:.2f} |
| bare model, as the pipeline calls it (IOBinding) | {bb["median"]:.2f} | {bb["p99"]:.2f} | {bb["mean"]:.2f} |
| async `detect` (pipeline + thread-pool hop) | {a["median"]:.2f} | {a["p99"]:.2f} | {a["mean"]:.2f} |

Pipeline stages (median): {stages}.

- Median end to end: {p["median"]:.2f} ms; target {t["median_ms_max"]:.0f} ms: {ok[t["median_met"]]}.
- Pipeline overhead over the bare model: {100 * r["overhead"]:.1f}%; target {100 * t["overhead_max"]:.0f}%:
  {ok[t["overhead_met"]]}. Over the IOBinding call the pipeline makes: {100 * r["overhead_vs_bound"]:.1f}%
  (the part of the gain that is in calling the network, not around it, is the difference).

Machine: {m["cpu"]}, {m["cores"]} cores; Python {m["python"]}, onnxruntime {m["onnxruntime"]},
numpy {m["numpy"]}, Pillow {m["pillow"]}, simplejpeg {m["simplejpeg"]}; {m["platform"]}.
"""


if __name__ == "__main__":
    target = Path(sys.argv[1]) if len(sys.argv) > 1 else Path("results")
    summary = run(target)
    print((target / "perception.md").read_text())
