"""Frame sequence writer that turns rendered snapshots into a movie.

Contract
--------
``FrameWriter(out_dir, movie='mp4'|'gif'|'none', fps=20)``

* ``write(img)`` saves ``out_dir/frames/frame_00000.png``, ``frame_00001.png``, ...
  at once (``img``: uint8 array of shape (H, W, 3)), so the frames survive a crash.
* ``close()`` assembles ``out_dir/movie.mp4`` (H.264 ``libx264``, ``yuv420p``, frames
  padded with white to even width and height) or ``out_dir/movie.gif`` from the frame
  files written so far by this writer, and returns the movie path; it returns None
  when no frame was written or ``movie='none'``.  It is safe in a ``finally`` block:
  it is idempotent and never raises for a failed encode (it warns instead; the PNG
  frames stay on disk).  If ffmpeg is unavailable or the mp4 encode fails, it falls
  back to a gif with a warning.

Frames of differing size are padded (white, bottom/right) to the largest one.
"""

from __future__ import annotations

import os
import warnings
from pathlib import Path

import numpy as np

MOVIES = ("mp4", "gif", "none")


class FrameWriter:
    """Write PNG frames now, a movie on ``close()``.

    out_dir: output folder (created).  movie: 'mp4', 'gif' or 'none'.
    fps: movie frame rate, frames per second.
    """

    def __init__(self, out_dir, movie: str = "mp4", fps: float = 20):
        if movie not in MOVIES:
            raise ValueError(f"movie must be one of {MOVIES}, got {movie!r}")
        if fps <= 0:
            raise ValueError(f"fps must be > 0, got {fps}")
        self.out_dir = Path(out_dir)
        self.frames_dir = self.out_dir / "frames"
        self.frames_dir.mkdir(parents=True, exist_ok=True)
        self.movie = movie
        self.fps = float(fps)
        self.frames: list[Path] = []
        self.movie_path: Path | None = None
        self._closed = False

    @property
    def n_frames(self) -> int:
        return len(self.frames)

    def write(self, img) -> Path:
        """Save one frame (uint8 (H, W, 3)) as the next PNG; returns its path."""
        import imageio.v3 as iio

        if self._closed:
            raise RuntimeError("FrameWriter is closed")
        img = np.asarray(img)
        if img.dtype != np.uint8 or img.ndim != 3 or img.shape[2] not in (3, 4):
            raise ValueError(f"expected uint8 (H, W, 3) image, got {img.dtype} {img.shape}")
        path = self.frames_dir / f"frame_{len(self.frames):05d}.png"
        iio.imwrite(path, img[..., :3])
        self.frames.append(path)
        return path

    def close(self) -> Path | None:
        """Assemble the movie from the frames written so far; see module docstring."""
        if self._closed:
            return self.movie_path
        self._closed = True
        frames = [f for f in self.frames if f.exists()]
        if not frames or self.movie == "none":
            return None
        kind = self.movie
        if kind == "mp4":
            try:
                self.movie_path = self._write_mp4(frames)
                return self.movie_path
            except Exception as exc:  # ffmpeg missing or encode failed
                warnings.warn(f"mp4 encoding failed ({exc}); writing a gif instead",
                              RuntimeWarning, stacklevel=2)
                kind = "gif"
        try:
            self.movie_path = self._write_gif(frames)
        except Exception as exc:
            warnings.warn(f"gif encoding failed ({exc}); frames kept in {self.frames_dir}",
                          RuntimeWarning, stacklevel=2)
        return self.movie_path

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    # ------------------------------------------------------------ internals

    def _target_shape(self, frames, even: bool):
        from PIL import Image

        h = w = 0
        for f in frames:
            with Image.open(f) as im:
                w, h = max(w, im.width), max(h, im.height)
        if even:
            h, w = h + h % 2, w + w % 2
        return h, w

    def _frames(self, frames, shape):
        """Yield frames as uint8 (H, W, 3), padded white to ``shape``."""
        import imageio.v3 as iio

        H, W = shape
        for f in frames:
            img = np.asarray(iio.imread(f))[..., :3]
            if img.shape[:2] != (H, W):
                out = np.full((H, W, 3), 255, np.uint8)
                out[:img.shape[0], :img.shape[1]] = img
                img = out
            yield img

    def _write_mp4(self, frames) -> Path:
        import imageio.v2 as iio2
        import imageio_ffmpeg

        imageio_ffmpeg.get_ffmpeg_exe()   # raises when no ffmpeg binary can be found
        path = self.out_dir / "movie.mp4"
        tmp = self.out_dir / "movie.part.mp4"
        writer = iio2.get_writer(tmp, format="FFMPEG", mode="I", fps=self.fps,
                                 codec="libx264", pixelformat="yuv420p",
                                 macro_block_size=1, ffmpeg_log_level="error")
        try:
            try:
                for img in self._frames(frames, self._target_shape(frames, even=True)):
                    writer.append_data(img)
            finally:
                writer.close()
        except BaseException:
            tmp.unlink(missing_ok=True)
            raise
        os.replace(tmp, path)
        return path

    def _write_gif(self, frames) -> Path:
        from PIL import Image

        path = self.out_dir / "movie.gif"
        imgs = (Image.fromarray(a) for a in
                self._frames(frames, self._target_shape(frames, even=False)))
        first = next(imgs)
        first.save(path, save_all=True, append_images=imgs, loop=0,
                   duration=max(int(round(1000.0 / self.fps)), 20))
        return path
