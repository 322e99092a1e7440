"""Optional live window showing rendered frames while a simulation runs.

Contract
--------
``LiveView.try_open(title, res)`` returns a ``LiveView`` when an X display is
reachable, else prints one line saying why and returns None, so a run goes on
headless::

    live = LiveView.try_open("drum", (W, H))   # None when headless
    ...
    if live: live.show(img)                     # img from render(): uint8 (H, W, 3)
    ...
    if live: live.close()

* The window is a ``taichi.GUI`` (X11), imported lazily on ``try_open``: importing
  this module never imports Taichi.  ``ti.GUI`` fed with numpy arrays needs no
  ``ti.init`` (checked with Taichi 1.7.4), so a ``LiveView`` may be opened before or
  after ``ti.init``; it creates no Taichi field and launches no kernel.
* Without ``DISPLAY`` it prints ``no display found (DISPLAY unset): running headless``.
  If the window cannot be opened it prints ``could not open a window on DISPLAY=...
  (<reason>): running headless``.
* ``show(img)``: ``img`` is uint8 (H, W, 3), row 0 at the top (z up), as made by
  ``ssf_taichi.io.render.render``.  ``ti.GUI.set_image`` wants ``[i, j]`` with i the
  column from the left and j the row from the **bottom**, shape (W, H, 3), so the
  image is flipped vertically and transposed (``to_gui_image``).  An image of
  another size is resampled (nearest) to the window.  Closing the window or
  pressing Escape makes the view unavailable; later ``show`` calls are no-ops.
"""

from __future__ import annotations

import os

import numpy as np

HEADLESS_MSG = "no display found (DISPLAY unset): running headless"


def to_gui_image(img: np.ndarray, res: tuple) -> np.ndarray:
    """uint8 (H, W, 3), row 0 on top -> uint8 (W, H, 3) for ``ti.GUI.set_image``.

    res: window size (W, H), px; other image sizes are resampled (nearest).
    """
    img = np.asarray(img)
    if img.ndim != 3 or img.shape[2] < 3:
        raise ValueError(f"expected (H, W, 3) image, got shape {img.shape}")
    W, H = res
    if img.shape[:2] != (H, W):
        rows = (np.arange(H) * img.shape[0]) // H
        cols = (np.arange(W) * img.shape[1]) // W
        img = img[rows[:, None], cols[None, :]]
    if img.dtype != np.uint8:
        img = np.clip(img, 0, 255).astype(np.uint8)
    return np.ascontiguousarray(img[::-1, :, :3].transpose(1, 0, 2))


class LiveView:
    """A live window; build with ``try_open``."""

    def __init__(self, gui, res: tuple):
        self._gui = gui
        self.res = tuple(int(v) for v in res)

    @classmethod
    def try_open(cls, title: str, res: tuple) -> "LiveView | None":
        """Open a window of ``res = (width, height)`` px, or return None (headless)."""
        display = os.environ.get("DISPLAY")
        if not display:
            print(HEADLESS_MSG, flush=True)
            return None
        try:
            import taichi as ti

            gui = ti.GUI(title, res=(int(res[0]), int(res[1])), show_gui=True)
        except Exception as exc:  # no X server, no taichi, bad res, ...
            reason = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            print(f"could not open a window on DISPLAY={display} ({reason}): running headless",
                  flush=True)
            return None
        return cls(gui, res)

    open = try_open

    @property
    def available(self) -> bool:
        """True while the window is open."""
        if self._gui is None:
            return False
        if not self._gui.running:
            self.close()
            return False
        return True

    def show(self, img: np.ndarray, screenshot=None) -> bool:
        """Display one frame (uint8 (H, W, 3), z up); returns ``available``.

        screenshot: optional file path where Taichi saves the shown window content.
        """
        if not self.available:
            return False
        gui = self._gui
        gui.set_image(to_gui_image(img, self.res))
        gui.show(None if screenshot is None else str(screenshot))
        for e in gui.get_events(gui.PRESS):
            if e.key in (gui.ESCAPE, gui.EXIT):
                self.close()
        return self.available

    def close(self) -> None:
        """Close the window (idempotent)."""
        gui, self._gui = self._gui, None
        if gui is not None:
            gui.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
