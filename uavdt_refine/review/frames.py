"""Frames for the browser: downscaled JPEGs, a bounded LRU cache, and background prefetch.

The review app's latency budget (click -> new frame on screen) is dominated by getting a frame
into the browser, so frames are prepared ahead: when a flag is shown, the frames of the next few
flags in the queue are decoded, resized and JPEG-encoded on a background thread. Only the small
encoded display JPEGs are cached (about 60-120 kB each at 1024x540), in an LRU with a fixed
number of entries, so memory does not grow with sequence length.

Without images (a GT-only dataset) every frame is a blank canvas of the dataset's image size.
"""

from __future__ import annotations

import base64
import threading
from collections import OrderedDict
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass

import cv2
import numpy as np

from uavdt_refine.formats import IMAGE_HEIGHT, IMAGE_WIDTH
from uavdt_refine.layout import DatasetRoot


@dataclass(frozen=True)
class FrameConfig:
    """How frames are prepared for the browser.

    display_width: frames wider than this are downscaled (aspect kept) before encoding; smaller
        images are never upscaled. Lower it to cut transfer and decode time on slow links.
    jpeg_quality: 1-100; lower is smaller and faster to send, with visible blocking below ~60.
    cache_frames: how many encoded frames the LRU keeps (memory ~ cache_frames x 100 kB).
    prefetch_workers: background threads preparing upcoming frames (1 is plenty: a frame takes
        ~10 ms to decode, resize and encode).
    """

    display_width: int = 1024
    jpeg_quality: int = 80
    cache_frames: int = 96
    prefetch_workers: int = 1

    def __post_init__(self) -> None:
        if not 64 <= self.display_width <= 8192:
            raise ValueError(f"display_width must be 64..8192 pixels, got {self.display_width}")
        if not 1 <= self.jpeg_quality <= 100:
            raise ValueError(f"jpeg_quality must be 1..100, got {self.jpeg_quality}")
        if self.cache_frames < 1:
            raise ValueError(f"cache_frames must be >= 1, got {self.cache_frames}")
        if not 1 <= self.prefetch_workers <= 8:
            raise ValueError(f"prefetch_workers must be 1..8, got {self.prefetch_workers}")


@dataclass(frozen=True)
class DisplayFrame:
    """One frame ready for the browser.

    ``data_uri`` is the JPEG as a ``data:`` URI; ``width``/``height`` the displayed size;
    ``source_width``/``source_height`` the original image size (box coordinates live there);
    ``kind`` is 'image', 'blank' (the dataset has no images) or 'missing' (this file is absent
    or unreadable).
    """

    sequence: str
    frame: int
    data_uri: str
    width: int
    height: int
    source_width: int
    source_height: int
    kind: str

    def rgb(self) -> np.ndarray:
        """The displayed pixels (decoded again from the JPEG), RGB uint8."""
        encoded = base64.b64decode(self.data_uri.split(",", 1)[1])
        bgr = cv2.imdecode(np.frombuffer(encoded, np.uint8), cv2.IMREAD_COLOR)
        return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


class FrameSource:
    """Display frames of a dataset, cached and prefetched. Thread-safe."""

    def __init__(self, dataset: DatasetRoot, config: FrameConfig | None = None):
        self.dataset = dataset
        self.config = config or FrameConfig()
        self._cache: OrderedDict[tuple[str, int], DisplayFrame] = OrderedDict()
        self._pending: dict[tuple[str, int], Future[DisplayFrame]] = {}
        self._lock = threading.Lock()
        self._executor = ThreadPoolExecutor(self.config.prefetch_workers,
                                            thread_name_prefix="frame-prefetch")
        self._sizes: dict[str, tuple[int, int]] = {}
        self.hits = 0
        self.misses = 0

    def close(self) -> None:
        self._executor.shutdown(wait=False, cancel_futures=True)

    def source_size(self, sequence: str) -> tuple[int, int]:
        """(width, height) of a sequence's images; the UAVDT size without images."""
        if sequence not in self._sizes:
            size = (IMAGE_WIDTH, IMAGE_HEIGHT)
            path = self.dataset.image_path(sequence, 1)
            if path is not None and path.is_file():
                image = cv2.imread(str(path), cv2.IMREAD_COLOR)
                if image is not None:
                    size = (int(image.shape[1]), int(image.shape[0]))
            self._sizes[sequence] = size
        return self._sizes[sequence]

    def get(self, sequence: str, frame: int) -> DisplayFrame:
        """The display frame, from the cache, a prefetch in flight, or prepared now."""
        key = (sequence, int(frame))
        with self._lock:
            cached = self._cache.get(key)
            if cached is not None:
                self._cache.move_to_end(key)
                self.hits += 1
                return cached
            pending = self._pending.get(key)
            self.misses += 1
        if pending is not None:
            return pending.result()
        prepared = self.prepare(*key)
        self._store(prepared)
        return prepared

    def cached(self, sequence: str, frame: int) -> bool:
        with self._lock:
            return (sequence, int(frame)) in self._cache

    def prefetch(self, keys: list[tuple[str, int]]) -> None:
        """Prepare these frames in the background (most wanted first); already cached or
        pending ones are skipped. Prefetching more frames than the cache holds is pointless,
        so the list is cut at half the cache size."""
        for sequence, frame in keys[: max(1, self.config.cache_frames // 2)]:
            key = (sequence, int(frame))
            with self._lock:
                if key in self._cache or key in self._pending:
                    continue
                future = self._executor.submit(self.prepare, *key)
                self._pending[key] = future
            future.add_done_callback(lambda done, key=key: self._prefetched(key, done))

    def _prefetched(self, key: tuple[str, int], future: Future[DisplayFrame]) -> None:
        if future.cancelled() or future.exception() is not None:
            with self._lock:
                self._pending.pop(key, None)
            return
        self._store(future.result())

    def _store(self, prepared: DisplayFrame) -> None:
        key = (prepared.sequence, prepared.frame)
        with self._lock:
            self._pending.pop(key, None)
            self._cache[key] = prepared
            self._cache.move_to_end(key)
            while len(self._cache) > self.config.cache_frames:
                self._cache.popitem(last=False)

    def __len__(self) -> int:
        with self._lock:
            return len(self._cache)

    def prepare(self, sequence: str, frame: int) -> DisplayFrame:
        """Decode, downscale and encode one frame now (no cache involved)."""
        source_width, source_height = self.source_size(sequence)
        path = self.dataset.image_path(sequence, frame)
        image, kind = None, "blank"
        if path is not None and self.dataset.has_images(sequence):
            image = cv2.imread(str(path), cv2.IMREAD_COLOR) if path.is_file() else None
            kind = "image" if image is not None else "missing"
        if image is None:
            image = _blank(source_width, source_height,
                           f"{sequence} frame {frame}: " + (
                               "no images in this dataset" if kind == "blank"
                               else "image file missing or unreadable"))
        else:
            source_height, source_width = image.shape[:2]
        width = min(self.config.display_width, source_width)
        height = max(1, round(source_height * width / source_width))
        if width != source_width:
            image = cv2.resize(image, (width, height), interpolation=cv2.INTER_AREA)
        ok, encoded = cv2.imencode(".jpg", image,
                                   [int(cv2.IMWRITE_JPEG_QUALITY), self.config.jpeg_quality])
        if not ok:  # pragma: no cover - OpenCV fails only on impossible input
            raise RuntimeError(f"cannot encode {sequence} frame {frame} as JPEG")
        uri = "data:image/jpeg;base64," + base64.b64encode(encoded.tobytes()).decode("ascii")
        return DisplayFrame(sequence, int(frame), uri, width, height, source_width,
                            source_height, kind)


def _blank(width: int, height: int, text: str) -> np.ndarray:
    image = np.full((height, width, 3), 48, np.uint8)
    cv2.putText(image, text, (20, 40), cv2.FONT_HERSHEY_SIMPLEX, 0.8, (200, 200, 200), 1,
                cv2.LINE_AA)
    return image
