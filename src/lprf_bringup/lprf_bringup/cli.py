"""`lprf up`, `lprf demo` and `lprf live-view`."""

from __future__ import annotations


def register(sub):
    from . import bringup, demo, live_view

    for module in (bringup, demo, live_view):
        module.register(sub)
