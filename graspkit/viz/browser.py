"""Screenshots of static scene pages with a headless Chromium (pictures for the docs and tests).

meshcat draws with WebGL. Headless Chromium without a GPU renders it in software (SwiftShader);
recent versions want ``--enable-unsafe-swiftshader`` to allow that, which is harmless for our
own local pages. The scene is drawn by ``requestAnimationFrame`` after the page loads, so the
screenshot waits a virtual-time budget instead of a wall-clock delay.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import tempfile
from pathlib import Path

import numpy as np

from graspkit.errors import BrowserError, BrowserNotFound, ConfigError
from graspkit.typed import AnyArray

#: Executable names tried, in order, after ``$GRASPKIT_CHROMIUM``.
CHROMIUM_NAMES = ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable")
#: Flags of every run: headless, no sandbox (root in CI), software WebGL, no network chatter.
CHROMIUM_FLAGS = (
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--enable-unsafe-swiftshader",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--disable-default-apps",
    "--disable-extensions",
    "--no-first-run",
    "--hide-scrollbars",
    "--mute-audio",
)


def find_chromium() -> str | None:
    """Path of a Chromium executable: ``$GRASPKIT_CHROMIUM`` or the first of :data:`CHROMIUM_NAMES`
    on ``PATH``; ``None`` when there is none."""
    override = os.environ.get("GRASPKIT_CHROMIUM")
    if override:
        return override if Path(override).is_file() else shutil.which(override)
    for name in CHROMIUM_NAMES:
        found = shutil.which(name)
        if found:
            return found
    return None


def screenshot(
    html_path: str | Path,
    png_path: str | Path,
    *,
    size: tuple[int, int] = (800, 600),
    budget_ms: int = 4000,
    chromium: str | None = None,
    timeout: float = 120.0,
) -> Path:
    """Open a local HTML page in headless Chromium and save a PNG screenshot.

    Args:
        html_path: the page (e.g. written by :meth:`graspkit.viz.Scene.save_html`).
        png_path: where to write the picture.
        size: window ``(width, height)`` [px].
        budget_ms: virtual time the page runs before the shot [ms] (WebGL needs a few frames).
        chromium: executable; default :func:`find_chromium`.
        timeout: wall-clock limit of the browser run [s].

    Raises:
        BrowserNotFound: no Chromium. BrowserError: it failed or wrote no picture.
    """
    exe = chromium or find_chromium()
    if exe is None:
        raise BrowserNotFound(["$GRASPKIT_CHROMIUM", *CHROMIUM_NAMES])
    page = Path(html_path).resolve()
    if not page.is_file():
        raise ConfigError("html_path", f"{page} does not exist")
    w, h = (int(size[0]), int(size[1]))
    if w <= 0 or h <= 0:
        raise ConfigError("size", f"expected positive (width, height) pixels, got {size}")
    out = Path(png_path).resolve()
    out.unlink(missing_ok=True)
    with tempfile.TemporaryDirectory(prefix="graspkit-chromium-") as profile:
        cmd = [
            exe, *CHROMIUM_FLAGS, f"--user-data-dir={profile}", f"--screenshot={out}",
            f"--window-size={w},{h}", f"--virtual-time-budget={int(budget_ms)}", page.as_uri(),
        ]  # fmt: skip
        try:
            run = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, check=False)
        except subprocess.TimeoutExpired:
            raise BrowserError(f"{exe} did not finish within {timeout} s on {page}") from None
        except OSError as exc:
            raise BrowserError(f"cannot run {exe}: {exc}") from None
    if run.returncode != 0 or not out.is_file():
        tail = "\n".join(run.stderr.strip().splitlines()[-5:])
        raise BrowserError(f"{exe} exited with {run.returncode} and wrote no {out.name}:\n{tail}")
    return out


def read_png(path: str | Path) -> AnyArray:
    """The picture as an ``(H, W, 3)`` uint8 RGB array."""
    from PIL import Image

    with Image.open(path) as img:
        return np.asarray(img.convert("RGB"))


__all__ = ["CHROMIUM_FLAGS", "CHROMIUM_NAMES", "find_chromium", "read_png", "screenshot"]
