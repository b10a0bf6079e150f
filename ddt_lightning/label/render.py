"""How a snippet is shown: CartPole as a looping animation of the env's own rendering, MNIST as a strip of its
digit images, anything else by its feature plot alone (the page draws the plot from the snippet's features).

Media are made once per snippet and cached; :class:`MediaCache` renders ahead on a worker thread, so an answer never
waits for rendering.
"""

from __future__ import annotations

import io
import os
import threading
from collections import OrderedDict
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np

from ddt_lightning.data.trajectories import TrajectorySet

Side = tuple[int, int, int]  # (trajectory, start, length) in the pool
# How much smaller a CartPole frame is shown (gymnasium renders 600 x 400), and how much larger an MNIST digit.
CARTPOLE_SCALE = 2
DIGIT_SCALE = 3
FRAME_MS = 100


@dataclass(frozen=True)
class Domain:
    """What the states are: ``cartpole`` (with the feature positions of cart position and pole angle), ``image``
    (states are images) or ``features``."""

    kind: str
    position_feature: int | None = None
    angle_feature: int | None = None

    @property
    def media_type(self) -> str | None:
        """The media's MIME type (``None``: the feature plot alone)."""
        return {"cartpole": "image/gif", "image": "image/png"}.get(self.kind)


def domain_of(data_config: dict, state_shape: tuple[int, ...]) -> Domain:
    """The domain of a data module's config and its states' shape."""
    from ddt_lightning.envs.fixed_horizon import CARTPOLE_IDS

    init_args = data_config.get("init_args") or {}
    features = init_args.get("features")
    if data_config.get("class_path", "").endswith("GymPreferenceDataModule") \
            and init_args.get("env_id", "CartPole-v1") in CARTPOLE_IDS:
        features = list(range(4)) if features is None else list(features)
        if 0 in features and 2 in features:
            return Domain("cartpole", features.index(0), features.index(2))
    if len(state_shape) >= 2:
        return Domain("image")
    return Domain("features")


class CartPoleRenderer:
    """Frames of gymnasium's CartPole ``rgb_array`` rendering, drawn from a cart position and a pole angle."""

    def __init__(self) -> None:
        # pygame draws off screen (no display is needed), and without its greeting on stdout.
        os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
        os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
        # SDL (initialised by the first render) would catch SIGTERM to post a quit event that nothing reads, so
        # `kill <pid>` would no longer stop the server; the default action must stay.
        os.environ.setdefault("SDL_NO_SIGNAL_HANDLERS", "1")
        import gymnasium as gym

        self.env = gym.make("CartPole-v1", render_mode="rgb_array")
        self.env.reset(seed=0)
        self.lock = threading.Lock()

    def frames(self, positions: np.ndarray, angles: np.ndarray) -> list[np.ndarray]:
        """One frame per step; the velocities do not change the picture, so they are drawn as 0."""
        with self.lock:
            frames = []
            for position, angle in zip(positions, angles):
                self.env.unwrapped.state = np.array([position, 0.0, angle, 0.0])
                frames.append(self.env.render())
            return frames


def gif_bytes(frames: list[np.ndarray], scale: int = 2) -> bytes:
    """A looping GIF of the frames, ``scale`` times smaller (box-averaged, so one-pixel lines stay)."""
    from PIL import Image

    # A few flat colours: a fast palette loses nothing, and the GIF is made several times faster than by the
    # default one (about 40 ms for 20 frames, against 240 ms).
    images = [Image.fromarray(frame).reduce(scale).quantize(colors=16, method=Image.Quantize.FASTOCTREE,
                                                            dither=Image.Dither.NONE) for frame in frames]
    buffer = io.BytesIO()
    images[0].save(buffer, format="GIF", save_all=True, append_images=images[1:], duration=FRAME_MS, loop=0)
    return buffer.getvalue()


def strip_bytes(images: np.ndarray) -> bytes:
    """The images ``[T, H, W]`` (values in [0, 1] or [0, 255]) side by side as one PNG, scaled up."""
    from PIL import Image

    images = images.reshape(images.shape[0], *images.shape[-2:]).astype(np.float32)
    if images.max() <= 1.0:
        images = images * 255.0
    gap = np.full((images.shape[1], 2), 255.0, dtype=np.float32)
    row = np.concatenate([part for image in images for part in (image, gap)][:-1], axis=1)
    picture = Image.fromarray(row.clip(0, 255).astype(np.uint8))
    picture = picture.resize((picture.width * DIGIT_SCALE, picture.height * DIGIT_SCALE), Image.Resampling.NEAREST)
    buffer = io.BytesIO()
    picture.save(buffer, format="PNG")
    return buffer.getvalue()


def snippet_states(pool: TrajectorySet, side: Side) -> np.ndarray:
    """The snippet's states ``[T, *state_shape]``."""
    trajectory, start, length = side
    return pool.states[pool.state_index[trajectory, start:start + length]].numpy()


class MediaCache:
    """Each snippet's media, made once and kept (the newest ``capacity``), rendered ahead on a worker thread."""

    def __init__(self, pool: Callable[[], TrajectorySet], domain: Domain, capacity: int = 2048) -> None:
        self.pool, self.domain, self.capacity = pool, domain, capacity
        self.cache: OrderedDict[Side, bytes] = OrderedDict()
        self.pending: dict[Side, Future] = {}
        self.lock = threading.Lock()
        self.worker = ThreadPoolExecutor(max_workers=1, thread_name_prefix="ddt-label-render")
        self.renderer = CartPoleRenderer() if domain.kind == "cartpole" else None

    def render(self, side: Side) -> bytes:
        """Make the snippet's media now."""
        states = snippet_states(self.pool(), side)
        if self.domain.kind == "cartpole":
            flat = states.reshape(states.shape[0], -1)
            frames = self.renderer.frames(flat[:, self.domain.position_feature], flat[:, self.domain.angle_feature])
            return gif_bytes(frames, CARTPOLE_SCALE)
        return strip_bytes(states)

    def _store(self, side: Side, media: bytes) -> bytes:
        with self.lock:
            self.cache[side] = media
            self.cache.move_to_end(side)
            while len(self.cache) > self.capacity:
                self.cache.popitem(last=False)
            self.pending.pop(side, None)
        return media

    def get(self, side: Side) -> bytes:
        """The snippet's media: from the cache, from a render in flight, or made now."""
        with self.lock:
            if side in self.cache:
                self.cache.move_to_end(side)
                return self.cache[side]
            future = self.pending.get(side)
        if future is not None:
            return future.result()
        return self._store(side, self.render(side))

    def ahead(self, sides: list[Side]) -> None:
        """Start rendering the snippets not cached yet, in order, on the worker."""
        if self.domain.media_type is None:
            return
        with self.lock:
            todo = [side for side in sides if side not in self.cache and side not in self.pending]
            for side in todo:
                self.pending[side] = self.worker.submit(lambda side=side: self._store(side, self.render(side)))

    def close(self) -> None:
        """Stop the worker."""
        self.worker.shutdown(wait=False, cancel_futures=True)
