"""Video files from BGR frames: H.264 .mp4 through imageio-ffmpeg, animated .gif through Pillow.

H.264 in yuv420p is what browsers, players and chat apps open; OpenCV's own mp4v fourcc often
is not, which is why mp4 goes through ffmpeg (bundled by imageio-ffmpeg).
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

log = logging.getLogger("echo_model.viz.video")

FORMATS = (".mp4", ".gif")


class VideoError(ValueError):
    """The output cannot be written (unknown extension, bad size, encoder failure)."""


GIF_COLOURS = 128
GIF_PALETTE_FRAMES = 24  # frames held back to choose the one palette every frame of a GIF shares


class VideoWriter:
    """Write (H, W, 3) uint8 BGR frames to `path` (.mp4 or .gif, chosen by the extension).

    A GIF gets one palette for all frames (from the first frames plus `palette_hint`, the BGR
    colours the drawing uses), so colours do not flicker between frames and Pillow's optimiser
    can keep unchanged pixels out of each frame: a third to half the size of per-frame palettes.
    """

    def __init__(self, path: str | Path, fps: float, size: tuple[int, int],
                 palette_hint: np.ndarray | None = None) -> None:
        self.path = Path(path)
        self.suffix = self.path.suffix.lower()
        if self.suffix not in FORMATS:
            raise VideoError(f"{self.path}: output must end in one of {FORMATS}, got {self.path.suffix or 'no extension'!r}")
        if not fps > 0:
            raise VideoError(f"{self.path}: fps must be > 0, got {fps}")
        w, h = size
        if self.suffix == ".mp4" and (w % 2 or h % 2):
            raise VideoError(f"{self.path}: H.264 needs an even frame size, got {w}x{h}")
        self.fps, self.size, self.frames = float(fps), (int(w), int(h)), 0
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._gif: list = []
        self._held: list[np.ndarray] = []  # GIF frames waiting for the palette
        self._palette = None
        self._hint = None if palette_hint is None else np.asarray(palette_hint, dtype=np.uint8).reshape(-1, 3)
        self._mp4 = None
        if self.suffix == ".mp4":
            import imageio_ffmpeg

            self._mp4 = imageio_ffmpeg.write_frames(
                str(self.path), self.size, fps=self.fps, codec="libx264", pix_fmt_in="rgb24", pix_fmt_out="yuv420p",
                quality=7, macro_block_size=2, ffmpeg_log_level="error", output_params=["-preset", "veryfast"],
            )
            self._mp4.send(None)  # start ffmpeg

    def write(self, bgr: np.ndarray) -> None:
        if bgr.shape != (self.size[1], self.size[0], 3) or bgr.dtype != np.uint8:
            raise VideoError(f"{self.path}: frame must be {self.size[1]}x{self.size[0]}x3 uint8, got {bgr.shape} {bgr.dtype}")
        rgb = np.ascontiguousarray(bgr[:, :, ::-1])
        if self._mp4 is not None:
            self._mp4.send(rgb)
        else:
            self._held.append(rgb)
            if len(self._held) >= GIF_PALETTE_FRAMES:
                self._quantize_held()
        self.frames += 1

    def _quantize_held(self) -> None:
        from PIL import Image

        if not self._held:
            return
        if self._palette is None:
            parts = self._held[:: max(1, len(self._held) // 6)]
            if self._hint is not None and len(self._hint):
                # one frame's worth of pixels split evenly among the drawing's colours, so the
                # median cut keeps a slot for each even when a colour is still rare on screen
                w, h = self.size
                cols = np.repeat(self._hint[:, ::-1], -(-w * h // len(self._hint)), axis=0)[: w * h]
                if len(cols) < w * h:
                    cols = np.concatenate([cols, np.repeat(cols[-1:], w * h - len(cols), axis=0)])
                parts = [*parts, cols.reshape(h, w, 3)]
            mosaic = Image.fromarray(np.concatenate(parts, axis=0))
            self._palette = mosaic.quantize(colors=GIF_COLOURS, method=Image.Quantize.MEDIANCUT, dither=Image.Dither.NONE)
        for rgb in self._held:
            self._gif.append(Image.fromarray(rgb).quantize(palette=self._palette, dither=Image.Dither.NONE))
        self._held = []

    def close(self) -> None:
        if self._mp4 is not None:
            self._mp4.close()
            self._mp4 = None
        elif self._held or self._gif:
            self._quantize_held()
            duration_ms = max(20, int(round(1000.0 / self.fps / 10.0)) * 10)  # GIF delays are in 10 ms units
            if abs(1000.0 / self.fps - duration_ms) > 5:
                log.info("%s: GIF plays at %.1f fps (delays are multiples of 10 ms)", self.path, 1000.0 / duration_ms)
            self._gif[0].save(self.path, save_all=True, append_images=self._gif[1:], duration=duration_ms, loop=0,
                              optimize=True, disposal=1)
            self._gif = []
        if self.frames == 0:
            raise VideoError(f"{self.path}: no frames were written")

    def __enter__(self) -> "VideoWriter":
        return self

    def __exit__(self, exc_type, *exc: object) -> None:
        if exc_type is None:
            self.close()
        elif self._mp4 is not None:
            self._mp4.close()
