"""What a person sees while collecting demonstrations: the views of a ``Collector``.

A view is told three things by the collector (``serlfd_cli.demos.collector``): a ``message``
(a line of text and its kind), an ``update`` after every key that changed something (the event:
``reset``, ``step``, ``undo``, ``help`` or ``key``), and ``close`` at the end. Views never change
the episode.

- ``LineView``: one line of text per message (a log, a pipe, a terminal that cannot redraw;
  the scripted demo recorder uses it).
- ``ScreenView`` (``views.screen``): the scene redrawn in place in the terminal: the Pacman maze
  or the top-down map of the robot table, with its numbers and predicates.
- ``RerunView`` (``views.rerun_view``): the camera image, p and the reward streamed live to a
  Rerun viewer.

The robot table's top-down map reads each kind of scene in its own way (a ``TopView`` of
``views.robot_map``). A view module registers the map it draws for a domain
(``register_top_view(domain, view)``) and the screen looks the domain's up (``top_view_of``);
the domain's spec never names a view.
"""

from __future__ import annotations

from typing import Any, TextIO

VIEWS = ("terminal", "rerun", "lines")

# message kinds: "info", "step" (one step's line), "ready" (an episode starts), "over" (an
# episode ends), "saved", "help" (the key map), "warn", "end" (the closing summary)


TOP_VIEWS: dict[str, Any] = {}  # domain name -> the top-down map its scenes are drawn with


def register_top_view(domain: str, view: Any) -> None:
    """Draw ``domain``'s scenes with ``view`` (a ``views.robot_map.TopView``)."""
    TOP_VIEWS[domain] = view


def top_view_of(domain: str) -> Any | None:
    """The top-down map registered for a domain (its name), None where none is."""
    return TOP_VIEWS.get(domain)


class View:
    """The hooks a Collector calls; a view overrides the ones it needs."""

    def open(self, collector: Any) -> None:
        pass

    def message(self, text: str, kind: str = "info") -> None:
        pass

    def update(self, collector: Any, event: str) -> None:
        pass

    def close(self, collector: Any) -> None:
        pass


class LineView(View):
    """Every message as lines of text on a stream (what ``serlfd collect`` printed before the
    screen view existed; still used where the terminal cannot redraw, and by scripts)."""

    def __init__(self, stream: TextIO):
        self.stream = stream

    def message(self, text: str, kind: str = "info") -> None:
        self.stream.write(text + "\n")
        self.stream.flush()
