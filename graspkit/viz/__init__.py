"""meshcat visual inspection: robot, object, contacts, grasps, plans and simulation replays.

The top layer: nothing in graspkit imports it, and meshcat is imported only when a
:class:`Scene` is made, so ``import graspkit`` (and ``import graspkit.viz``) never loads it.
Scenes are drawn offline and written as self-contained HTML (:meth:`Scene.save_html`), or live
on a meshcat server on localhost (:meth:`Scene.serve`). :mod:`graspkit.viz.browser` takes
screenshots of the HTML with a headless Chromium.
"""

from __future__ import annotations

from graspkit.viz.scene import Scene
from graspkit.viz.window import RecordingWindow

__all__ = ["RecordingWindow", "Scene"]
