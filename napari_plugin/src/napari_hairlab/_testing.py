"""A user at the keyboard and mouse, for tests and benchmarks: real Qt events on napari's canvas.

Keys go through Qt to napari's key bindings, clicks and drags through Qt and vispy
to napari's mouse callbacks, exactly as a person's would. :class:`StallMeter` times
the longest the event loop went without turning while an action ran.
"""

from __future__ import annotations

import time

import numpy as np

from ._layers import to_screen

__all__ = ["canvas_widget", "key", "click", "drag", "hover", "StallMeter", "wait_until"]


def canvas_widget(viewer):
    return viewer.window._qt_viewer.canvas.native


def _app():
    from qtpy.QtWidgets import QApplication

    return QApplication.instance()


def _point(viewer, world):
    from qtpy.QtCore import QPointF

    x, y = to_screen(viewer, world[-2], world[-1])
    return QPointF(float(x), float(y))


def _mouse(widget, kind, pos, button, buttons, modifiers):
    from qtpy.QtGui import QMouseEvent

    glob = widget.mapToGlobal(pos.toPoint()).toPointF() if hasattr(pos, "toPoint") else pos
    ev = QMouseEvent(kind, pos, glob, button, buttons, modifiers)
    _app().sendEvent(widget, ev)


def _mods(shift: bool):
    from qtpy.QtCore import Qt

    return Qt.KeyboardModifier.ShiftModifier if shift else Qt.KeyboardModifier.NoModifier


def hover(viewer, world) -> None:
    """Move the mouse (no button) over world position `world` (frame, row, col)."""
    from qtpy.QtCore import QEvent, Qt

    w = canvas_widget(viewer)
    _mouse(w, QEvent.Type.MouseMove, _point(viewer, world), Qt.MouseButton.NoButton, Qt.MouseButton.NoButton,
           _mods(False))
    _app().processEvents()


def click(viewer, world, *, shift: bool = False) -> None:
    """A left click at world position `world` (frame, row, col): move there, press, release."""
    from qtpy.QtCore import QEvent, Qt

    hover(viewer, world)
    w, p, left = canvas_widget(viewer), _point(viewer, world), Qt.MouseButton.LeftButton
    _mouse(w, QEvent.Type.MouseButtonPress, p, left, left, _mods(shift))
    _mouse(w, QEvent.Type.MouseButtonRelease, p, left, Qt.MouseButton.NoButton, _mods(shift))
    _app().processEvents()


def drag(viewer, start, end, *, shift: bool = False, steps: int = 5) -> None:
    """Press at world `start`, move in `steps` to `end` with the button held, release."""
    from qtpy.QtCore import QEvent, QPointF, Qt

    hover(viewer, start)
    w, left = canvas_widget(viewer), Qt.MouseButton.LeftButton
    a, b = _point(viewer, start), _point(viewer, end)
    _mouse(w, QEvent.Type.MouseButtonPress, a, left, left, _mods(shift))
    for t in np.linspace(0, 1, steps + 1)[1:]:
        p = QPointF(a.x() + t * (b.x() - a.x()), a.y() + t * (b.y() - a.y()))
        _mouse(w, QEvent.Type.MouseMove, p, Qt.MouseButton.NoButton, left, _mods(shift))
        _app().processEvents()
    _mouse(w, QEvent.Type.MouseButtonRelease, b, left, Qt.MouseButton.NoButton, _mods(shift))
    _app().processEvents()


def key(viewer, name: str) -> None:
    """Press and release a key on the canvas, e.g. ``"Enter"``, ``"N"``, ``"Right"``, ``"Ctrl+Shift+Z"``."""
    from qtpy.QtCore import QEvent, Qt
    from qtpy.QtGui import QKeyEvent

    parts = name.split("+")
    mods = Qt.KeyboardModifier.NoModifier
    for m in parts[:-1]:
        mods |= {"Ctrl": Qt.KeyboardModifier.ControlModifier, "Shift": Qt.KeyboardModifier.ShiftModifier,
                 "Alt": Qt.KeyboardModifier.AltModifier}[m]
    k = parts[-1]
    special = {"Enter": Qt.Key.Key_Return, "Escape": Qt.Key.Key_Escape, "Delete": Qt.Key.Key_Delete,
               "Backspace": Qt.Key.Key_Backspace, ".": Qt.Key.Key_Period, ",": Qt.Key.Key_Comma}
    code = special.get(k, getattr(Qt.Key, f"Key_{k.upper() if len(k) == 1 else k}", None))  # "A"; "Right", "F1"
    if code is None:
        raise ValueError(f"name: no key {k!r}")
    if len(k) == 1:  # what the key types: a letter is upper case with Shift
        text = k.upper() if "Shift" in parts[:-1] else k.lower()
    else:
        text = ""
    w = canvas_widget(viewer)
    w.setFocus()
    for kind in (QEvent.Type.KeyPress, QEvent.Type.KeyRelease):
        _app().sendEvent(w, QKeyEvent(kind, code, mods, text))
    _app().processEvents()


def wait_until(predicate, timeout: float = 60.0) -> bool:
    """Turn the event loop until `predicate()` holds (True) or `timeout` seconds pass (False)."""
    t0 = time.perf_counter()
    while time.perf_counter() - t0 < timeout:
        _app().processEvents()
        if predicate():
            return True
        time.sleep(0.005)
    return False


class StallMeter:
    """The longest time (s) the Qt event loop did not turn while the ``with`` block and what it started ran.

    A zero-interval timer fires at every turn of the loop; the meter keeps the largest
    gap between two firings. Use :meth:`run` to turn the loop until work started in the
    block (a worker) is done.

    Examples
    --------
    >>> with StallMeter() as m:                               # doctest: +SKIP
    ...     key(viewer, "Enter")
    ...     m.run(lambda: controller.worker is None)
    >>> m.worst                                                # doctest: +SKIP
    0.031
    """

    def __init__(self):
        from qtpy.QtCore import QTimer

        self.worst = 0.0
        self.gaps: list[tuple[float, float]] = []  # (gap, when it began)
        self._last = None
        self._timer = QTimer()
        self._timer.setInterval(0)
        self._timer.timeout.connect(self._tick)

    def _tick(self) -> None:
        now = time.perf_counter()
        if self._last is not None:
            self.gaps.append((now - self._last, self._last))
            self.worst = max(self.worst, now - self._last)
        self._last = now

    def __enter__(self):
        self._last = time.perf_counter()
        self._timer.start()
        return self

    def __exit__(self, *exc):
        _app().processEvents()
        self._tick()
        self._timer.stop()
        return False

    def run(self, predicate, timeout: float = 120.0) -> bool:
        """Turn the event loop until `predicate()` holds."""
        return wait_until(predicate, timeout)


def name_capture(viewer, controller, truth2d, *, rng, noise: float = 2.5, right_px: float = 2.0) -> dict:
    """A seeded user names the first frame of two cameras the fast way, as a person would, with real events.

    For each strand (in ``hair.strands`` order) the user makes its lowest stripe that is
    visible and detected (the stripe overlay shows it) in either naming camera the target (a click in the list, unless
    it
    already is), clicks it a few pixels off (`noise`), looks at the proposed names of
    the strand in both cameras against `truth2d` (TRUTH2D) and fixes each wrong one: a
    drag of a ring onto its stripe, H over a ring that should not be there, a click on a
    stripe left unnamed. The click on the next strand accepts the names; Enter accepts
    the last.

    A name is right when it sits on the stripe: within `right_px` of the truth, or on
    the detection a click at the truth snaps to (what a careful user would pick).

    Returns
    -------
    dict
        actions (clicks + keys + drags), clicks, keys, drags, names and names right,
        not-visible marks and those right, the cameras complete, the fixes made, seconds.
    """
    from hairlab.labels import snap_click

    from ._layers import world_point

    st = controller.state
    f0 = st.naming_frame()
    t = truth2d[truth2d.frame == f0].set_index(["camera", "strand", "stripe"])
    pair = controller.pair
    n = {"clicks": 0, "keys": 0, "drags": 0}
    why: dict[str, int] = {}  # actions by reason, to see where they go

    def count(kind, reason, k=1):
        n[kind] += k
        why[reason] = why.get(reason, 0) + k
    t_start = time.perf_counter()

    def seen(cam, s, j):
        k = (cam, s, int(j))
        return k in t.index and bool(t.loc[k, "in_frame"]) and float(t.loc[k, "visible"]) >= 0.5

    def truth_xy(cam, s, j):
        r = t.loc[(cam, s, int(j))]
        return float(r.x), float(r.y)

    def on_stripe(cam, s, j, x, y) -> bool:
        """On the stripe: near the truth, or on the detection a click at the truth snaps to."""
        tx, ty = truth_xy(cam, s, j)
        if np.hypot(x - tx, y - ty) <= right_px:
            return True
        sx, sy, snapped = snap_click(tx, ty, st.frame_detections(cam, f0), color=st.colors[s][int(j)], tolerance=4.0)
        return snapped and np.hypot(x - sx, y - sy) < 0.5

    def wrong(row) -> str | None:
        k = (row.camera, row.strand, int(row.stripe))
        if np.isfinite(row.x):
            if k not in t.index:
                return "ring"
            return None if on_stripe(*k, row.x, row.y) else ("ring" if seen(*k) else "hidden")
        return "missing" if seen(*k) else None

    def aim(cam, s, j):
        tx, ty = truth_xy(cam, s, j)
        return world_point(viewer, cam, tx + rng.uniform(-noise, noise), ty + rng.uniform(-noise, noise), f0)

    def taken_as_is(cam, s, j) -> bool:
        """The dock's rule: a click names the upcoming point, or, when that came by itself, the stripe of
        its strand that the click's dye and the proposal's fit say (a hidden root needs no detour)."""
        up = controller.upcoming()  # the dock says what the next click names
        if up == (s, j):
            return True
        return up is not None and up[0] == s and not (controller.target_chosen and up == controller.target)

    def name_one(cam, s, j):
        if not taken_as_is(cam, s, j):
            controller.set_target((s, j))  # a click in the list of points left to do
            count("clicks", "target")
        click(viewer, aim(cam, s, j))
        count("clicks", "strand")
        wait_until(lambda: not controller.proposing)
        p = controller.proposals
        if p is None and st.status(cam).get((s, j)) == "named":
            return  # the click named it at once (it completed a named strand)
        mine = p[(p.strand == s) & (p.camera == cam) & (p.stripe == j)] if p is not None else p
        other = p is not None and p.strand.iloc[0] == s and controller.target != (s, j)  # taken as another stripe
        if p is None or other or not len(mine) or not np.isfinite(mine.x.iloc[0]):
            if p is not None:
                key(viewer, "Escape")  # taken for another strand: discard, say which, click again
                count("keys", "reclick")
            controller.set_target((s, j))
            click(viewer, aim(cam, s, j))
            wait_until(lambda: not controller.proposing)
            count("clicks", "reclick", 2)
            p = controller.proposals
            mine = p[(p.strand == s) & (p.camera == cam) & (p.stripe == j)] if p is not None else p
        if p is not None and len(mine) and np.isfinite(mine.x.iloc[0]) \
                and not on_stripe(cam, s, j, mine.x.iloc[0], mine.y.iloc[0]):
            start = world_point(viewer, cam, mine.x.iloc[0], mine.y.iloc[0], f0)
            drag(viewer, start, aim(cam, s, j))  # snapped onto the wrong stripe: the ring dragged onto it
            count("drags", "reclick")

    def detected(cam, s, j) -> bool:  # the stripe overlay shows it: the user can see there is a detection
        tx, ty = truth_xy(cam, s, j)
        return snap_click(tx, ty, st.frame_detections(cam, f0), color=st.colors[s][int(j)], tolerance=3.0)[2]

    missed, fixes = [], []
    for strand in st.colors:
        todo = [(c, j) for c in pair for j in range(len(st.colors[strand])) if seen(c, strand, j)
                and detected(c, strand, j) and (strand, j) not in st.status(c)]
        if not todo:
            continue
        cam, j = sorted(todo, key=lambda p: (p[1], pair.index(p[0])))[0]  # the root where either camera sees it
        name_one(cam, strand, j)
        props = controller.proposals
        if props is None:
            continue
        for i, row in props.iterrows():
            what = wrong(row)
            if what:
                fixes.append((row.camera, row.strand, int(row.stripe), what))
            if what == "ring" and seen(row.camera, row.strand, row.stripe):
                start = world_point(viewer, row.camera, row.x, row.y, f0)
                drag(viewer, start, aim(row.camera, row.strand, row.stripe))
                count("drags", "fix ring")
            elif what in ("ring", "hidden"):
                hover(viewer, world_point(viewer, row.camera, row.x, row.y, f0))
                key(viewer, "H")
                count("keys", "fix hidden")
            elif what == "missing":  # a click on it adds it to the proposal
                click(viewer, aim(row.camera, row.strand, row.stripe))
                count("clicks", "fix missing")
                wait_until(lambda: not controller.proposing)
                if controller.proposals is None or controller.proposals.strand.iloc[0] != strand:
                    key(viewer, "Escape")  # taken for the next strand (this one accepted): drop that, come back
                    count("keys", "fix missing")
                    missed.append((row.camera, row.strand, int(row.stripe)))
                    break
                if not np.isfinite(controller.proposals.loc[i, "x"]):
                    missed.append((row.camera, row.strand, int(row.stripe)))
        # the next strand's click accepts these names; the last ones need Enter
    key(viewer, "Enter")
    count("keys", "enter")
    for cam, s, j in missed:  # named alone afterwards: target, click, Enter
        if st.status(cam).get((s, j)) == "named":
            continue
        name_one(cam, s, j)
        if controller.proposals is not None:  # else the click named it: nothing more of it was found
            key(viewer, "Enter")
            count("keys", "alone")
    if any(st.progress(c)[0] + st.progress(c)[1] < st.progress(c)[2] for c in pair):
        hover(viewer, world_point(viewer, pair[0], -50.0, -50.0, f0))  # over no camera: both naming cameras
        key(viewer, "Shift+H")  # what is left nobody can see there
        count("keys", "rest hidden")
    lab = st.labels[st.labels.camera.isin(pair)]
    ok = [on_stripe(c, s, j, x, y) if (c, s, j) in t.index else False
          for c, s, j, x, y in zip(lab.camera, lab.strand, lab.stripe, lab.x, lab.y)]
    nv = st.not_visible[st.not_visible.camera.isin(pair)]
    nv_ok = [not seen(c, s, j) for c, s, j in zip(nv.camera, nv.strand, nv.stripe)]
    return {**n, "actions": sum(n.values()), "names": len(lab), "names_right": int(sum(ok)),
            "not_visible": len(nv), "not_visible_right": int(sum(nv_ok)),
            "complete": [c for c in pair if c in st.complete_cameras()], "fixes": fixes, "why": why,
            "seconds": time.perf_counter() - t_start}
