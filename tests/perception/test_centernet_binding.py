"""CenterNet's IOBinding path (preallocated per-thread output buffers) gives what plain ``session.run`` gives,
and stays correct with frames processed on several threads at once."""

from __future__ import annotations

import threading
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
from PIL import Image

from services.perception.centernet import CenterNetDetector


def _photos(sample: Callable[[str], Path]) -> list[np.ndarray]:
    return [np.asarray(Image.open(sample(name)).convert("RGB")) for name in ("bus.jpg", "dog.jpg")]


def test_bound_heads_equal_session_run(centernet: CenterNetDetector, sample: Callable[[str], Path]) -> None:
    for pixels in _photos(sample):
        tensor = centernet.preprocess(pixels)
        keypoints, wh = centernet.run(tensor)
        bound_keypoints, bound_wh = centernet._run_bound(tensor)
        assert bound_keypoints.shape == keypoints.shape and bound_wh.shape == wh.shape
        np.testing.assert_array_equal(bound_keypoints, keypoints)
        np.testing.assert_array_equal(bound_wh, wh)


def test_detect_is_thread_safe_with_per_thread_buffers(
    centernet: CenterNetDetector, sample: Callable[[str], Path]
) -> None:
    photos = _photos(sample)
    expected = [centernet.detect(p) for p in photos]
    threads: set[int] = set()

    def detect(i: int) -> list[object]:
        threads.add(threading.get_ident())
        return list(centernet.detect(photos[i % 2]))

    with ThreadPoolExecutor(max_workers=3) as pool:
        results = list(pool.map(detect, range(24)))
    assert len(threads) > 1
    assert all(r == expected[i % 2] for i, r in enumerate(results))
