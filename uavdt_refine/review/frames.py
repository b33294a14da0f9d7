"""Frames for the browser: downscaled JPEGs, a bounded LRU cache, and background prefetch.

The review app's latency budget (click -> new frame on screen) is dominated by getting a frame
into the browser, so frames are prepared ahead: when a flag is shown, the frames of the next few
flags in the queue are decoded, resized and JPEG-encoded on a background thread. Besides whole
frames, a request can name a region and an output size: the flag view's crops and the
filmstrip's thumbnails are prepared, cached and prefetched the same way. Only the small encoded
JPEGs are cached (15-30 kB for a 512 px wide frame, 5-20 kB for a crop), in an LRU with a fixed
number of entries, so memory does not grow with sequence length; the last few decoded source
images are kept too, so the frame, crop and thumbnail of one frame cost one decode.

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

    display_width: the width whole frames are sent at (the app's overview is laid out at this
        width); wider frames are downscaled (aspect kept), smaller ones never upscaled. The
        flag view shows the detail, so the overview can be small; lower it to cut transfer and
        decode time on slow links, raise it for a sharper overview.
    jpeg_quality: 1-100, for frames and crops; lower is smaller and faster to send, with
        visible blocking below ~60.
    cache_frames: how many encoded images (frames, crops, thumbnails) the LRU keeps (memory ~
        cache_frames x 30 kB).
    prefetch_workers: background threads preparing upcoming frames (1 is plenty: a frame takes
        ~10 ms to decode, resize and encode).
    """

    display_width: int = 512
    jpeg_quality: int = 80
    cache_frames: int = 256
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
    or unreadable); ``region`` the (left, top, width, height) of the source shown, None for the
    whole image.
    """

    sequence: str
    frame: int
    data_uri: str
    width: int
    height: int
    source_width: int
    source_height: int
    kind: str
    region: tuple[int, int, int, int] | None = None

    @property
    def view_box(self) -> tuple[int, int, int, int]:
        """The source rectangle the image shows (left, top, width, height)."""
        return self.region or (0, 0, self.source_width, self.source_height)

    def rgb(self) -> np.ndarray:
        """The displayed pixels (decoded again from the JPEG), RGB uint8."""
        encoded = base64.b64decode(self.data_uri.split(",", 1)[1])
        bgr = cv2.imdecode(np.frombuffer(encoded, np.uint8), cv2.IMREAD_COLOR)
        return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


Region = tuple[int, int, int, int]
Request = tuple[str, int] | tuple[str, int, Region | None, tuple[int, int] | None]
DECODED_KEPT = 4  # source images kept decoded: one frame's overview, crop and thumbnail


class FrameSource:
    """Display frames of a dataset, and crops of them, cached and prefetched. Thread-safe.

    A request is ``(sequence, frame)`` for the whole frame at the display width, or
    ``(sequence, frame, region, size)`` for the source ``region`` (left, top, width, height)
    resized to ``size`` (width, height).
    """

    def __init__(self, dataset: DatasetRoot, config: FrameConfig | None = None):
        self.dataset = dataset
        self.config = config or FrameConfig()
        self._cache: OrderedDict[tuple, DisplayFrame] = OrderedDict()
        self._pending: dict[tuple, Future[DisplayFrame]] = {}
        self._decoded: OrderedDict[tuple[str, int], tuple[np.ndarray, str]] = OrderedDict()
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

    def get(self, sequence: str, frame: int, region: Region | None = None,
            size: tuple[int, int] | None = None) -> DisplayFrame:
        """The display frame (or its crop), from the cache, a prefetch in flight, or prepared
        now."""
        key = _key((sequence, frame, region, size))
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
        self._store(key, prepared)
        return prepared

    def cached(self, sequence: str, frame: int, region: Region | None = None,
               size: tuple[int, int] | None = None) -> bool:
        with self._lock:
            return _key((sequence, frame, region, size)) in self._cache

    def prefetch(self, requests: list[Request]) -> None:
        """Prepare these frames or crops in the background (most wanted first); already cached
        or pending ones are skipped. Prefetching more than the cache holds is pointless, so
        the list is cut at half the cache size."""
        for request in requests[: max(1, self.config.cache_frames // 2)]:
            key = _key(request)
            with self._lock:
                if key in self._cache or key in self._pending:
                    continue
                future = self._executor.submit(self.prepare, *key)
                self._pending[key] = future
            future.add_done_callback(lambda done, key=key: self._prefetched(key, done))

    def _prefetched(self, key: tuple, future: Future[DisplayFrame]) -> None:
        if future.cancelled() or future.exception() is not None:
            with self._lock:
                self._pending.pop(key, None)
            return
        self._store(key, future.result())

    def _store(self, key: tuple, prepared: DisplayFrame) -> None:
        with self._lock:
            self._pending.pop(key, None)
            self._cache[key] = prepared
            self._cache.move_to_end(key)
            while len(self._cache) > self.config.cache_frames:
                self._cache.popitem(last=False)

    def __len__(self) -> int:
        with self._lock:
            return len(self._cache)

    def prepare(self, sequence: str, frame: int, region: Region | None = None,
                size: tuple[int, int] | None = None) -> DisplayFrame:
        """Decode, crop, resize and encode one frame now (no cache of encoded images)."""
        image, kind = self._decode(sequence, int(frame))
        source_height, source_width = image.shape[:2]
        if region is None:
            width = min(self.config.display_width, source_width)
            height = max(1, round(source_height * width / source_width))
        else:
            left, top, region_width, region_height = _inside(region, source_width,
                                                             source_height)
            region = (left, top, region_width, region_height)
            image = image[top:top + region_height, left:left + region_width]
            width, height = size or (region_width, region_height)
        if (width, height) != (image.shape[1], image.shape[0]):
            shrinking = width < image.shape[1]
            image = cv2.resize(image, (width, height), interpolation=cv2.INTER_AREA
                               if shrinking else cv2.INTER_CUBIC)
        ok, encoded = cv2.imencode(".jpg", image,
                                   [int(cv2.IMWRITE_JPEG_QUALITY), self.config.jpeg_quality])
        if not ok:  # pragma: no cover - OpenCV fails only on impossible input
            raise RuntimeError(f"cannot encode {sequence} frame {frame} as JPEG")
        uri = "data:image/jpeg;base64," + base64.b64encode(encoded.tobytes()).decode("ascii")
        return DisplayFrame(sequence, int(frame), uri, width, height, source_width,
                            source_height, kind, region)

    def _decode(self, sequence: str, frame: int) -> tuple[np.ndarray, str]:
        """The source image (BGR) and its kind, from the small decoded cache or the disk."""
        key = (sequence, frame)
        with self._lock:
            kept = self._decoded.get(key)
            if kept is not None:
                self._decoded.move_to_end(key)
                return kept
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
        with self._lock:
            self._decoded[key] = (image, kind)
            while len(self._decoded) > DECODED_KEPT:
                self._decoded.popitem(last=False)
        return image, kind


def _key(request: Request) -> tuple:
    """The cache key of a request: (sequence, frame, region, size), size filled in."""
    sequence, frame, region, size = (tuple(request) + (None, None))[:4]
    if region is None:
        if size is not None:
            raise ValueError("an output size needs a region (the whole frame is sent at the "
                             "display width)")
        return str(sequence), int(frame), None, None
    region = tuple(int(v) for v in region)
    size = (region[2], region[3]) if size is None else (int(size[0]), int(size[1]))
    if min(region[2:] + size) < 1:
        raise ValueError(f"empty crop region {region} or size {size}")
    return str(sequence), int(frame), region, size


def _inside(region: Region, width: int, height: int) -> Region:
    """The part of ``region`` inside a width x height image (at least one pixel)."""
    left = min(max(0, region[0]), width - 1)
    top = min(max(0, region[1]), height - 1)
    right = max(left + 1, min(width, region[0] + region[2]))
    bottom = max(top + 1, min(height, region[1] + region[3]))
    return left, top, right - left, bottom - top


def _blank(width: int, height: int, text: str) -> np.ndarray:
    image = np.full((height, width, 3), 48, np.uint8)
    cv2.putText(image, text, (20, 40), cv2.FONT_HERSHEY_SIMPLEX, 0.8, (200, 200, 200), 1,
                cv2.LINE_AA)
    return image
