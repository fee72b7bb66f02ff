"""What the mouse and keys do on the canvas of one viewer: :class:`Controller` and its keys (:data:`KEYS`).

- A click names (naming, :mod:`._naming`) or selects; a drag corrects a point, in
  whichever camera the cursor is, whatever layer is active; the selected strand's point
  wins where points overlap.
- Keys are napari actions (``napari-hairlab:...``, listed and rebindable in
  *Preferences > Shortcuts*).
- Retracking after a correction runs in a worker; the tracks it writes reach the layers
  in place.

The widgets (:mod:`._widgets`) only show the controller's state and call its ``do_*`` actions.
"""

from __future__ import annotations

import time
import weakref

import numpy as np
import pandas as pd
from qtpy.QtCore import QObject, QTimer, Signal

from ._layers import (
    camera_at,
    follow_state,
    layers_of,
    layout_of,
    one_names_update,
    show_proposals,
    show_selection,
    ui,
    update_text,
    world_point,
    zoom_to_camera,
    zoom_to_grid,
)
from ._naming import _NO_SESSION, NamingActions, _one_line
from ._overlay import toggle_overlay
from ._state import drop_position, forget_state, session_of, state_for

__all__ = ["Controller", "KEYS", "controller_for", "CLICK_PX", "PICK_PX", "OVERLAP_PX", "RING_PX"]

#: a press that moves less than this (screen px) is a click
CLICK_PX = 3.0
#: a press this close (screen px) to a point grabs it
PICK_PX = 10.0
#: points this much farther than the nearest count as on top of it (the selected strand's wins)
OVERLAP_PX = 3.0
#: a press this close (screen px) to a proposed name's centre grabs its ring (a move under CLICK_PX fixes it)
RING_PX = 5.0
#: ms a deferred update waits so that the loop first draws what the turn changed (the canvas asks for its
#: draw at once; a timer never interrupts it)
AFTER_DRAW_MS = 20

#: action -> (default key, what it does); napari actions "napari-hairlab:<action>"
KEYS = {
    "undo": ("Ctrl+Z", "undo the last edit (naming, removing, not visible, moving, lost)"),
    "redo": ("Ctrl+Shift+Z", "redo it"),
    "accept": ("Enter", "accept the proposed names"),
    "discard": ("Escape", "discard the proposed names / clear the selection"),
    "next_problem": ("N", "next problem of the review list"),
    "previous_problem": ("Shift+N", "previous problem"),
    "mark_lost": ("L", "mark the selected point lost in this frame"),
    "not_visible": ("H", "not visible here: the point under the cursor (or the target) in this camera"),
    "rest_not_visible": ("Shift+H", "every point left to name in the camera under the cursor (else in both "
                                    "naming cameras) is not visible there"),
    "delete": ("Delete", "remove the selected name, or mark the selected tracked point lost"),
    "next_frame": (".", "next frame"),
    "previous_frame": (",", "previous frame"),
    "next_unnamed": ("U", "next unnamed point in the camera under the cursor"),
    "zoom": ("F", "zoom to the camera under the cursor; again: back (to the two naming cameras, or the grid)"),
    "toggle_names": ("T", "show or hide the names"),
    "toggle_overlay": ("O", "show or hide the 3D result reprojected into every camera (and where it disagrees)"),
    "toggle_colors": ("C", "colour the tracked points and trajectories by strand (as hairlab view --color-by "
                           "strand) or by dye"),
    "save": ("Ctrl+S", "save names and corrections"),
}

_CONTROLLERS: "weakref.WeakKeyDictionary" = weakref.WeakKeyDictionary()


def controller_for(viewer) -> "Controller":
    """The viewer's one :class:`Controller` (made on first use)."""
    # napari hands plugin widgets a proxy of the viewer; key bindings get the viewer itself
    viewer = getattr(viewer, "__wrapped__", viewer)
    c = _CONTROLLERS.get(viewer)
    if c is None:
        c = _CONTROLLERS[viewer] = Controller(viewer)
    return c


def _register_actions() -> None:
    """Register the keys once per process as napari actions on the viewer (rebindable by the user)."""
    from napari.components import ViewerModel
    from napari.utils.action_manager import action_manager

    for name, (key, what) in KEYS.items():
        full = f"napari-hairlab:{name}"
        if full in action_manager._actions:
            continue

        def command(viewer, name=name):
            c = _CONTROLLERS.get(viewer)
            if c is not None:
                c.act(name)

        action_manager.register_action(full, command, what, ViewerModel)
        action_manager.bind_shortcut(full, key)
    for key in ("Backspace",):
        action_manager.bind_shortcut("napari-hairlab:delete", key)


class Controller(NamingActions, QObject):
    """What the mouse and keys do on the canvas of one viewer; widgets show its state.

    Holds the UI state that is not the session's: the selected point, the naming target,
    the proposed names waiting for Enter, the retrack worker.
    """

    message = Signal(str)     # one line for the dock's status
    changed = Signal()        # target, selection, proposals or progress changed
    busy = Signal(bool)       # a retrack runs

    def __init__(self, viewer):
        super().__init__()
        self.viewer = viewer
        self.state = None
        self.naming = False
        self.target: tuple[str, int] | None = None
        self.target_chosen = False  # picked by the user, not advanced to by itself
        self.pair: list[str] = []
        self.selected: dict | None = None   # camera, frame, strand, stripe, x, y, kind
        self.proposals: pd.DataFrame | None = None
        self.review_index = -1
        self.worker = None
        self._retrack_again = False
        self._zoomed: str | tuple | None = None  # the camera (or the naming pair) filling the canvas
        self._proposer = None   # the worker proposing names
        self._finder = None     # the worker finding the naming frame's stripes on a recording not detected yet
        self._soon: dict = {}
        _register_actions()
        viewer.mouse_drag_callbacks.append(self._on_drag)
        viewer.mouse_move_callbacks.append(self._on_move)
        viewer.layers.events.inserted.connect(lambda *_: self.bind())
        viewer.layers.events.removed.connect(lambda *_: self._unbind_if_closed())
        self.bind()

    # -- session ---------------------------------------------------------------------------
    def bind(self):
        st = state_for(self.viewer)
        if st is None or st is self.state:
            return self.state
        self.state = st
        follow_state(self.viewer, st, later=self.later)
        st.corrections_changed.connect(self._schedule_retrack)
        st.labels_changed.connect(self.changed.emit)
        st.history_changed.connect(self.changed.emit)
        named = [c for c in st.cameras if st.progress(c)[0]]
        self.pair = (named + [c for c in st.cameras if c not in named])[:2]
        self.target = self._next_target(self.pair[0], None) if self.pair else None  # named nor not visible
        self.target_chosen = False
        for layer in self.viewer.layers:
            self._own_delete(layer)
        self.viewer.dims.axis_labels = ("frame", *self.viewer.dims.axis_labels[1:])
        from . import _worker

        if _worker.enabled and st.session.output("detections").exists():
            _worker.warm()  # the worker's start-up and imports, while the user looks
            _worker.prepare(st)  # and the tracker, so the first correction retracks only what it changes
        if st.tracks is not None and st.tracks_outdated():
            self.say("the tracks on disk are older than your corrections: retracking")
            self._schedule_retrack()
        self.changed.emit()
        return st

    def _unbind_if_closed(self) -> None:
        """The session's last layer is gone: forget it, so that opening it again here starts afresh (its layers,
        names and marks made anew, its files read again)."""
        if self.state is None or session_of(self.viewer) is not None:
            return
        from ._layers import UI

        if self.worker is not None:  # a retrack still running writes its tracks; this view no longer shows them
            self._retrack_again = False
        self.state = None
        self.proposals = None
        forget_state(self.viewer)
        UI.pop(self.viewer, None)
        self.say("the session's layers are closed; open it again to go on")
        self.changed.emit()

    def _own_delete(self, layer) -> None:
        # Delete on one of our points layers is an edit of the session, never of the layer alone
        if layer.metadata.get("hairlab_session") and hasattr(layer, "bind_key"):
            for key in ("Delete", "Backspace"):
                layer.bind_key(key, lambda _layer: self.act("delete"), overwrite=True)

    def say(self, text: str) -> None:
        self.message.emit(text)

    def later(self, fn, key=None, *, after_draw: bool = False) -> None:
        """Run `fn` at a coming turn of the event loop, once per `key` however often it was asked for until
        then (heavy layer updates get a turn each).

        `after_draw`: not before the loop has drawn what this turn changed, for heavy updates
        that can wait (the trajectories after a retrack): they get a turn and a draw of their own.
        """
        key = key if key is not None else id(fn)
        if key not in self._soon:
            QTimer.singleShot(AFTER_DRAW_MS if after_draw else 0, lambda: self._run_soon(key))
        self._soon[key] = fn

    def _run_soon(self, key) -> None:
        fn = self._soon.pop(key, None)
        if fn is not None:
            fn()

    def frame(self) -> int:
        return int(self.viewer.dims.current_step[0]) if self.viewer.dims.ndim else 0

    # -- keys ------------------------------------------------------------------------------
    def act(self, name: str):
        """Do what key `name` of :data:`KEYS` does (also what the dock's buttons call)."""
        if self.bind() is None:
            self.say(_NO_SESSION)
            return None
        with one_names_update(self.viewer):
            return getattr(self, f"do_{name}")()

    def do_undo(self):
        what = self.state.undo()
        self._target_after_undo()
        self.say(f"undid: {what}" if what else "nothing to undo")
        return what

    def do_redo(self):
        what = self.state.redo()
        self._target_after_undo()
        self.say(f"redid: {what}" if what else "nothing to redo")
        return what

    def do_save(self):
        paths = self.state.save()
        self.say(f"saved {', '.join(p.name for p in paths)}")
        return paths

    def do_next_frame(self):
        self.viewer.dims.set_current_step(0, min(self.frame() + 1, self.state.session.n_frames - 1))

    def do_previous_frame(self):
        self.viewer.dims.set_current_step(0, max(self.frame() - 1, 0))

    def do_toggle_overlay(self):
        return toggle_overlay(self.viewer)

    def do_toggle_colors(self):
        """C: the tracked points and trajectories coloured by strand, or again by dye; returns the mode."""
        from ._layers import set_color_by

        by = "dye" if ui(self.viewer).get("color_by", "dye") == "strand" else "strand"
        set_color_by(self.viewer, self.state, by)
        self.say("coloured by strand (C: by dye)" if by == "strand" else "coloured by dye (C: by strand)")
        return by

    def do_toggle_names(self):
        u = ui(self.viewer)
        u["texts"] = not u["texts"]
        update_text(self.viewer)
        self.say("names shown" if u["texts"] else "names hidden (T shows them)")

    def _camera_under_cursor(self) -> str | None:
        where = camera_at(self.viewer, self.viewer.cursor.position)
        return where[0] if where else None

    def do_zoom(self):
        """F: zoom to the camera under the cursor; over that camera again (or over none): back home, to the
        two cameras being named while naming, else to the grid."""
        cam = self._camera_under_cursor() or (self.selected or {}).get("camera")
        if cam is None or self._zoomed == cam:
            home = self.pair if self.naming and self.pair else None
            zoom_to_camera(self.viewer, home) if home else zoom_to_grid(self.viewer)
            self._zoomed = tuple(home) if home else None
            self.say(f"back to {' and '.join(home)}" if home else "back to every camera")
        else:
            zoom_to_camera(self.viewer, cam)
            self._zoomed = cam
            self.say(f"zoomed to {cam} (F again: back)")

    def _target_after_undo(self) -> None:
        """While naming, a target that came by itself goes back to the first point left (an undone name is
        to do again); one the user picked stays."""
        if self.naming and self.pair and not self.target_chosen:
            self.set_target(self._next_target(self.pair[0], None), chosen=False)

    def pan_zoom_everywhere(self) -> None:
        layers = layers_of(self.viewer)
        active = layers.get("points") or layers.get("names")
        if active is not None:
            self.viewer.layers.selection.active = active
        for layer in layers.values():
            if hasattr(layer, "mode"):
                layer.mode = "pan_zoom"

    def _candidates(self, kinds):
        """(kind, layer, indices) of the points at the current frame in the layers of `kinds` that are shown."""
        have = layers_of(self.viewer)
        f = self.frame()
        for kind in kinds:
            layer = have.get(kind)
            if layer is None or not layer.visible or not len(layer.data):
                continue
            yield kind, layer, np.flatnonzero(np.rint(layer.data[:, 0]) == f)

    def _pick(self, position, *, kinds=("proposals", "points", "names")) -> dict | None:
        """The point nearest `position` within :data:`PICK_PX` on screen; where points overlap (within
        :data:`OVERLAP_PX` of the nearest), the selected strand's."""
        from ._layers import _view

        zoom = float(_view(self.viewer).zoom)
        found = []  # (screen distance, of the selected strand, kind, layer, index)
        for kind, layer, idx in self._candidates(kinds):
            if not len(idx):
                continue
            d = np.hypot(layer.data[idx, 1] - position[-2], layer.data[idx, 2] - position[-1]) * zoom
            # the proposals layer holds the proposed rows that have a position, in order
            feats = self.proposals[self.proposals.x.notna()] if kind == "proposals" else layer.features
            strand = feats.strand.astype(str).to_numpy()[idx]
            near = np.flatnonzero(d <= PICK_PX)
            found += [(d[k], bool(self.selected) and strand[k] == self.selected["strand"], kind, layer, int(idx[k]))
                      for k in near]
        if not found:
            return None
        d0 = min(f[0] for f in found)
        close = [f for f in found if f[0] <= d0 + OVERLAP_PX]
        best = min(close, key=lambda f: (not f[1], f[0]))
        screen, _, kind, layer, i = best
        if kind == "proposals":
            rows = self.proposals[self.proposals.x.notna()]
            r = rows.iloc[i]
            return {"kind": kind, "index": rows.index[i], "camera": r.camera, "frame": int(r.frame),
                    "strand": r.strand, "stripe": int(r.stripe), "x": float(r.x), "y": float(r.y),
                    "screen_px": float(screen)}
        f = layer.features.iloc[i]
        cam, x, y = camera_at(self.viewer, layer.data[i])
        return {"kind": kind, "index": i, "camera": str(f.camera), "frame": int(round(layer.data[i, 0])),
                "strand": str(f.strand), "stripe": int(f.stripe), "x": x, "y": y,
                "status": str(f.status) if "status" in f else "labelled", "screen_px": float(screen)}

    def select(self, item: dict | None, *, quiet: bool = False) -> None:
        """Select `item` (from :meth:`_pick`; None: nothing); `quiet`: the caller says what happened."""
        self.selected = item
        show_selection(self.viewer, [] if item is None else
                       [(item["camera"], item["frame"], item["x"], item["y"])])
        update_text(self.viewer)  # the selected point's name comes first, in the draw that rings it
        if item is not None and not quiet:
            self.say(f"selected {item['strand']}:{item['stripe']} in {item['camera']} frame {item['frame']}"
                     + (f" ({item['status']})" if item.get("status") else ""))
        self.changed.emit()

    def drag(self, item: dict, drop_xy: tuple[float, float], *, exact: bool = False):
        """Apply a drag of `item` (from :meth:`_pick`) to pixel `drop_xy` of its camera."""
        st = self.state
        dets = st.frame_detections(item["camera"], item["frame"])
        x, y, how = drop_position((item["x"], item["y"]), drop_xy, dets,
                                  color=st.colors[item["strand"]][item["stripe"]],
                                  tolerance=st.config.labels.snap_tolerance, exact=exact)
        name = f"{item['strand']}:{item['stripe']} in {item['camera']}"
        if item["kind"] == "proposals":
            self.proposals.loc[item["index"], ["x", "y"]] = [x, y]
            show_proposals(self.viewer, self.proposals)
            self.say(f"proposed {name} moved {how}")
        elif item["kind"] == "names" or (item.get("status") == "labelled" and item["frame"] == st.naming_frame()):
            st.name(item["camera"], item["frame"], x, y, item["strand"], item["stripe"], exact=True)
            self.say(f"name {name} moved {how}")
        else:
            st.correct([{"camera": item["camera"], "frame": item["frame"], "strand": item["strand"],
                         "stripe": item["stripe"], "x": x, "y": y, "lost": False}])
            self.say(f"corrected {name} frame {item['frame']}: {how}; retracking")
        self._remember(item["camera"], item["strand"], item["stripe"])
        self.select({**item, "x": x, "y": y}, quiet=True)  # the status line keeps what the drag did
        return x, y, how

    def do_mark_lost(self):
        it = self.selected
        if it is None or it["kind"] != "points":
            self.say("select a tracked point first (click it), then L marks it lost")
            return None
        self.state.correct([{"camera": it["camera"], "frame": it["frame"], "strand": it["strand"],
                             "stripe": it["stripe"], "lost": True}])
        self.say(f"{it['strand']}:{it['stripe']} lost in {it['camera']} frame {it['frame']}; retracking")
        self.select(None)
        return it

    def do_delete(self):
        hover = self._pick(self.viewer.cursor.position, kinds=("proposals",)) if self.proposals is not None else None
        it = hover or self.selected
        if it is None:
            self.say("select a point first (click it)")
            return None
        if it["kind"] == "proposals":
            self.proposals.loc[it["index"], ["x", "y"]] = np.nan
            show_proposals(self.viewer, self.proposals)
            self.say(f"{it['strand']}:{it['stripe']} proposed as not visible in {it['camera']}")
        elif it["kind"] == "names" or (it.get("status") == "labelled" and it["frame"] == self.state.naming_frame()):
            self.state.unname(it["camera"], it["strand"], it["stripe"])
            self.say(f"removed the name {it['strand']}:{it['stripe']} in {it['camera']} (Ctrl+Z brings it back)")
        else:
            return self.do_mark_lost()
        self.select(None)
        return it

    # -- mouse -----------------------------------------------------------------------------
    def _on_move(self, viewer, event):
        """Hover: the point under the cursor gets its name drawn first, and a press on it drags it."""
        if self.state is None or getattr(event, "type", "") != "mouse_move" or event.buttons:
            return
        hit = self._pick(event.position)
        key = (hit["camera"], hit["strand"], hit["stripe"]) if hit else None
        u = ui(viewer)
        if u.get("hover") != key:
            u["hover"] = key
            self.later(lambda: update_text(viewer), key="texts")
        from ._layers import _view

        pan = hit is None  # over a point the mouse drags the point, not the view
        if _view(viewer).mouse_pan != pan:
            _view(viewer).mouse_pan = pan

    def _on_drag(self, viewer, event):
        if self.bind() is None or getattr(event, "button", 1) not in (1, None):
            return
        exact = "Shift" in {getattr(m, "name", str(m)) for m in getattr(event, "modifiers", ())}
        start_px = np.asarray(event.pos, float)
        start = tuple(event.position)
        hit = self._pick(start)
        moved = False
        yield
        while event.type == "mouse_move":
            moved = moved or np.hypot(*(np.asarray(event.pos, float) - start_px)) > CLICK_PX
            if moved and hit is not None:  # the ring follows the cursor; the edit happens on release
                show_selection(viewer, [(hit["camera"], hit["frame"], *self._pixel_in(hit["camera"], event.position))])
            yield
        end = tuple(event.position)
        moved = moved or np.hypot(*(np.asarray(event.pos, float) - start_px)) > CLICK_PX
        # a press on a proposed name's ring that moves at all, however little, fixes that ring: it never
        # names anew (a still click there still accepts and names the next strand, or adds a stripe)
        nudge = hit is not None and hit["kind"] == "proposals" and hit["screen_px"] <= RING_PX \
            and np.hypot(*(np.asarray(event.pos, float) - start_px)) >= 1.0
        with one_names_update(viewer):
            if moved or nudge:
                if hit is not None:
                    self.drag(hit, self._pixel_in(hit["camera"], end), exact=exact)
            elif self.naming:
                self.click(end, exact=exact)  # naming: a click names (H and Delete act on the ring under the cursor)
            else:
                self.select(hit)

    def _pixel_in(self, camera: str, position) -> tuple[float, float]:
        """Pixel (x, y) of world `position` in `camera`'s own image (even outside it)."""
        lay = layout_of(self.viewer)
        i = int(lay.index([camera])[0])
        return float(position[-1] - lay.offsets[i, 1]), float(position[-2] - lay.offsets[i, 0])

    # -- review ----------------------------------------------------------------------------
    def do_next_problem(self):
        return self.go_to_problem(self.review_index + 1)

    def do_previous_problem(self):
        return self.go_to_problem(self.review_index - 1)

    def go_to_problem(self, i: int) -> dict | None:
        """Show review row `i`: its frame, its camera filling the canvas round the point, the point selected."""
        rev = self.state.review
        if not 0 <= i < len(rev):
            self.say("no more problems in the list" if len(rev) else
                     "nothing to review (run track, triangulate and review)")
            return None
        self.review_index = i
        r = rev.iloc[i]
        cam, frame = str(r.camera), int(r.frame)
        self.viewer.dims.set_current_step(0, frame)
        zoom_to_camera(self.viewer, cam)
        self._zoomed = cam
        item = {"kind": "points", "camera": cam, "frame": frame, "strand": str(r.strand), "stripe": int(r.stripe),
                "x": float(r.x), "y": float(r.y), "status": "tracked"}
        layer = layers_of(self.viewer).get("points")
        if layer is not None:
            from ._layers import find_point

            j = find_point(layer, frame, cam, item["strand"], item["stripe"])
            if j is not None:
                x, y = self._pixel_in(cam, layer.data[j])
                item.update(index=j, status=str(layer.features.status.iloc[j]), x=x, y=y)
        if np.isfinite([item["x"], item["y"]]).all():
            from ._layers import _view

            _view(self.viewer).center = tuple(world_point(self.viewer, cam, item["x"], item["y"], frame)[1:])
        self.select(item)
        self.say(f"{i + 1}/{len(rev)}: {cam} frame {frame}, {r.strand}:{r.stripe}: {r.reason} (score {r.score:.1f}); "
                 "drag it onto its stripe, or L: lost")
        self.changed.emit()
        return {"camera": cam, "frame": frame, "strand": str(r.strand), "stripe": int(r.stripe)}

    # -- retracking ------------------------------------------------------------------------
    def _schedule_retrack(self) -> None:
        st = self.state
        if st is None or st.tracks is None or st.detections() is None:
            return
        if self.worker is not None:
            self._retrack_again = True
            return
        from napari.qt.threading import create_worker

        t0 = time.perf_counter()
        self.busy.emit(True)
        lay = layout_of(self.viewer)

        self.worker = create_worker(st.retrack, st.corrections, layout=lay)
        self.worker.returned.connect(lambda out: self._in_one_update(self._retracked, out, t0, st))
        self.worker.errored.connect(self._retrack_failed)
        self.worker.start()

    def _in_one_update(self, fn, *args):
        with one_names_update(self.viewer):
            return fn(*args)

    def _retracked(self, out, t0, st=None) -> None:
        tracks, frames, payload = out
        if st is not None and st is not self.state:  # the session was closed meanwhile (its file is written)
            self._worker_done()
            return
        self.state.set_tracks(tracks, frames, payload)
        span = "all frames" if frames is None else (f"frames {frames.start}-{frames.stop - 1}" if len(frames)
                                                    else "nothing changed")
        self.say(f"retracked {span} in {(time.perf_counter() - t0) * 1000:.0f} ms and wrote output/tracks2d.parquet; "
                 "triangulation is now stale (Run)")
        self._worker_done()

    def _retrack_failed(self, exc) -> None:
        self.say(f"retracking failed: {_one_line(exc)}")
        self._worker_done()

    def _worker_done(self) -> None:
        self.worker = None
        self.busy.emit(False)
        if self._retrack_again:
            self._retrack_again = False
            self._schedule_retrack()
