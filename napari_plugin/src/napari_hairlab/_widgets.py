"""Thin Qt widgets and key bindings over the plugin's model; the logic stays in hairlab and :mod:`._state`.

- :class:`Controller` (one per viewer): what the mouse and the keys do on the canvas, in
  whichever camera the cursor is: click to name (and see the rest of the strand
  proposed), drag a point to correct it, select, undo; runs retracking in a worker.
- :class:`NamingWidget`: the naming target, the two cameras named, per camera named +
  not visible against the total.
- :class:`ReviewWidget`: the ranked review list (``output/review.csv``).
- :class:`CorrectionWidget`: mark lost, retrack progress.
- :class:`PipelineWidget`: run detect / track / triangulate / review / strands / export in a
  worker thread with a progress bar.
- :class:`SaveWidget`, :class:`View3DWidget`, :class:`HelpWidget` (keys and marks).
- :class:`HairlabWidget`: all of them as tabs of one dock, with one status line.

Keys are napari actions (``napari-hairlab:...``, listed and rebindable in
*Preferences > Shortcuts*), see :data:`KEYS`.
"""

from __future__ import annotations

import subprocess
import sys
import time
import weakref
from pathlib import Path

import numpy as np
import pandas as pd
from qtpy.QtCore import QObject, QTimer, Signal
from qtpy.QtWidgets import (QAbstractItemView, QCheckBox, QComboBox, QHBoxLayout, QHeaderView, QLabel, QListWidget,
                            QProgressBar, QPushButton, QTableWidget, QTableWidgetItem, QTabWidget, QVBoxLayout,
                            QWidget)

from hairlab import registry
from hairlab.errors import HairlabError
from hairlab.labels import next_unnamed

from ._lazy import full_resolution, levels
from ._layers import (camera_at, follow_state, layers_of, layout_of, show_proposals, show_selection,
                      tracks_payload, ui, update_text, world_point, zoom_to_camera, zoom_to_grid)
from ._state import drop_position, session_of, state_for
from .convert import MARKS

__all__ = ["Controller", "NamingWidget", "ReviewWidget", "CorrectionWidget", "PipelineWidget", "SaveWidget",
           "View3DWidget", "HelpWidget", "HairlabWidget", "KEYS", "session_of", "controller_for"]

_NO_SESSION = "open a hairlab session first (File > Open Folder, or File > Open Sample > hairlab)"
#: a press that moves less than this (screen px) is a click
CLICK_PX = 3.0
#: a press this close (screen px) to a point grabs it
PICK_PX = 10.0
#: points this much farther than the nearest count as on top of it (the selected strand's wins)
OVERLAP_PX = 3.0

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
    "zoom": ("F", "zoom to the camera under the cursor; again: back to the grid"),
    "toggle_names": ("T", "show or hide the names"),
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


def _one_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return text[0] if text else type(exc).__name__


class Controller(QObject):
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
        self.pair: list[str] = []
        self.selected: dict | None = None   # camera, frame, strand, stripe, x, y, kind
        self.proposals: pd.DataFrame | None = None
        self.review_index = -1
        self.worker = None
        self._retrack_again = False
        self._zoomed: str | None = None
        self._proposer = None
        self._soon: dict = {}
        _register_actions()
        viewer.mouse_drag_callbacks.append(self._on_drag)
        viewer.mouse_move_callbacks.append(self._on_move)
        viewer.layers.events.inserted.connect(lambda *_: self.bind())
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
        self.target = next_unnamed(st.labels, st.colors, self.pair[0]) if self.pair else None
        for layer in self.viewer.layers:
            self._own_delete(layer)
        self.viewer.dims.axis_labels = ("frame", *self.viewer.dims.axis_labels[1:])
        if st.tracks is not None and st.tracks_outdated():
            self.say("the tracks on disk are older than your corrections: retracking")
            self._schedule_retrack()
        self.changed.emit()
        return st

    def _own_delete(self, layer) -> None:
        # Delete on one of our points layers is an edit of the session, never of the layer alone
        if layer.metadata.get("hairlab_session") and hasattr(layer, "bind_key"):
            for key in ("Delete", "Backspace"):
                layer.bind_key(key, lambda _layer: self.act("delete"), overwrite=True)

    def say(self, text: str) -> None:
        self.message.emit(text)

    def later(self, fn, key=None) -> None:
        """Run `fn` at a coming turn of the event loop, once per `key` however often it was asked for until
        then (the names are redrawn once per action; heavy layer updates get a turn each)."""
        key = key if key is not None else id(fn)
        if key not in self._soon:
            QTimer.singleShot(0, lambda: self._run_soon(key))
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
        return getattr(self, f"do_{name}")()

    def do_undo(self):
        what = self.state.undo()
        self.say(f"undid: {what}" if what else "nothing to undo")
        return what

    def do_redo(self):
        what = self.state.redo()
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

    def do_toggle_names(self):
        u = ui(self.viewer)
        u["texts"] = not u["texts"]
        update_text(self.viewer)
        self.say("names shown" if u["texts"] else "names hidden (T shows them)")

    def _camera_under_cursor(self) -> str | None:
        where = camera_at(self.viewer, self.viewer.cursor.position)
        return where[0] if where else None

    def do_zoom(self):
        cam = self._camera_under_cursor() or (self.selected or {}).get("camera")
        if self._zoomed is not None or cam is None:
            zoom_to_grid(self.viewer)
            self._zoomed = None
        else:
            zoom_to_camera(self.viewer, cam)
            self._zoomed = cam

    def do_next_unnamed(self):
        cam = self._camera_under_cursor() or (self.pair[0] if self.pair else None)
        if cam is None:
            return None
        nxt = next_unnamed(self._named_or_hidden(cam), self.state.colors, cam, after=self.target)
        self.set_target(nxt)
        self.say(f"next unnamed in {cam}: {nxt[0]}:{nxt[1]}" if nxt else f"every point of {cam} is done")
        return nxt

    def _named_or_hidden(self, camera: str) -> pd.DataFrame:
        """Names and "not visible" marks of `camera` as one LABELS-like table (for next_unnamed)."""
        st = self.state
        nv = st.not_visible[st.not_visible.camera == camera].assign(frame=0, x=np.nan, y=np.nan)
        return pd.concat([st.labels[st.labels.camera == camera], nv[list(st.labels.columns)]], ignore_index=True)

    def set_target(self, target) -> None:
        self.target = (str(target[0]), int(target[1])) if target else None
        self.changed.emit()

    # -- naming ----------------------------------------------------------------------------
    def set_naming(self, on: bool) -> None:
        self.naming = bool(on)
        if on and self.bind() is not None:
            self.viewer.dims.set_current_step(0, self.state.naming_frame())
            self.pan_zoom_everywhere()
            if self.pair:  # the two cameras named, side by side
                zoom_to_camera(self.viewer, self.pair)
                self._zoomed = self.pair[0]
            self.say(f"frame {self.state.naming_frame()}: click {self.target_text()} in any camera; hairlab "
                     "proposes the rest of the strand, Enter accepts")
        self.changed.emit()

    def pan_zoom_everywhere(self) -> None:
        layers = layers_of(self.viewer)
        active = layers.get("points") or layers.get("names")
        if active is not None:
            self.viewer.layers.selection.active = active
        for layer in layers.values():
            if hasattr(layer, "mode"):
                layer.mode = "pan_zoom"

    def target_text(self) -> str:
        return self._point_text(self.target)

    def _point_text(self, point) -> str:
        if not point:
            return "a stripe"
        s, j = point
        return f"{s}:{j} ({self.state.colors[s][j]})"

    def click(self, position, *, exact: bool = False):
        """Name the target at world `position` (frame, row, col) and propose the rest of its strand.

        The click answers at once (the point is ringed, the status says what it is); the
        proposal is made in a worker thread and shown when ready (:attr:`proposing`).
        """
        st = self.bind()
        if st is None:
            self.say(_NO_SESSION)
            return None
        where = camera_at(self.viewer, position)
        if where is None:
            self.say("click inside one of the cameras")
            return None
        if self.proposing:
            self.say("still proposing the last strand's names: a moment")
            return None
        cam, x, y = where
        frame = int(round(position[0]))
        if self.proposals is not None and frame == st.naming_frame():
            if self._add_to_proposal(cam, frame, x, y):
                return cam, x, y
            nxt = self.upcoming()
            if nxt is None or not (exact or st.snap(cam, frame, x, y, *nxt)[2]):
                strand = self.proposals.strand.iloc[0]
                self.say(f"no stripe left in {strand} here, nor {self._point_text(nxt)} of the next strand: Enter "
                         f"accepts {strand}; pick the target in the list to name another stripe")
                return None
            self.do_accept()  # a click on the next strand goes on to it: these names stand
        if frame != st.naming_frame():
            self.say(f"names are given in frame {st.naming_frame()}, where tracking starts; this is frame {frame} "
                     "(press , to go back)")
            return None
        if not self.target:
            self.say(f"every point of {cam} is named or marked not visible")
            return None
        strand, stripe = self.target
        if st.detections() is None:  # nothing to propose from yet: the click names just this point
            image = full_resolution(layers_of(self.viewer)["video"]).sources[st.cameras.index(cam)].frame(frame)
            sx, sy, snapped = (x, y, False) if exact else st.snap(cam, frame, x, y, strand, stripe, image=image)
            st.name(cam, frame, sx, sy, strand, stripe, exact=True)
            self._remember(cam, strand, stripe)
            self.say(f"{cam}: {strand}:{stripe} named at ({sx:.1f}, {sy:.1f}), {self._how(snapped, strand, stripe)}")
            self._advance(cam)
            return cam, sx, sy
        sx, sy, snapped = (x, y, False) if exact else st.snap(cam, frame, x, y, strand, stripe)
        show_selection(self.viewer, [(cam, frame, sx, sy)])
        self.say(f"{cam}: {strand}:{stripe} {self._how(snapped, strand, stripe)}; proposing the rest of {strand}…")
        self._start_proposal(cam, frame, sx, sy, strand, stripe)
        return cam, sx, sy

    @property
    def proposing(self) -> bool:
        """True while a worker makes the proposed names of the last click."""
        return self._proposer is not None

    def _how(self, snapped: bool, strand: str, stripe: int) -> str:
        dye = self.state.colors[strand][stripe]
        return f"({dye}) on the stripe" if snapped else \
            f"({dye}): no {dye} stripe within {self.state.config.labels.snap_tolerance:g} px, kept where clicked"

    def _start_proposal(self, cam, frame, x, y, strand, stripe) -> None:
        from napari.qt.threading import create_worker

        st = self.state
        det = st.detections()
        det, labels, calib = det[det.frame == frame], st.labels, st.session.calibration

        def job():
            return stripe, self._propose(det, labels, calib, cam, frame, x, y, strand, stripe)

        self._proposer = create_worker(job)
        self._proposer.returned.connect(lambda out: self._proposed(cam, strand, out))
        self._proposer.errored.connect(lambda exc: (self.say(f"no proposal: {_one_line(exc)}"), self._proposal_done()))
        self._proposer.start()

    def _proposal_done(self) -> None:
        self._proposer = None

    def _proposed(self, cam, strand, out) -> None:
        stripe, rows = out
        self._proposal_done()
        self._remember(cam, strand, stripe)
        self.proposals = rows
        show_proposals(self.viewer, rows)
        show_selection(self.viewer, [])
        n = int(rows.x.notna().sum())
        self.say(f"{strand}:{stripe} and {n - 1} more names of {strand} proposed in {' and '.join(self.pair_for(cam))}"
                 ": Enter (or a click on the next strand) accepts; drag a ring to fix it, H over it: not visible, "
                 "a click on an unringed stripe of it adds it; Esc discards")
        self.changed.emit()

    def _add_to_proposal(self, cam: str, frame: int, x: float, y: float) -> bool:
        """A click on a stripe the proposal left unnamed in `cam` names it; False if the click is not about it."""
        from hairlab.labels import stripe_at_click

        props = self.proposals
        mine = props[props.camera == cam]
        if not len(mine):
            return False
        strand = str(mine.strand.iloc[0])
        hit = stripe_at_click(x, y, mine, self.state.frame_detections(cam, frame), dyes=self.state.colors[strand],
                              tolerance=self.state.config.labels.snap_tolerance, reach=0.5)
        if hit is None:
            return False
        j, sx, sy = hit
        props.loc[(props.camera == cam) & (props.stripe == j), ["x", "y"]] = [sx, sy]
        show_proposals(self.viewer, props)
        self.say(f"added {strand}:{j} in {cam} to the proposed names; Enter accepts them")
        return True

    def pair_for(self, camera: str) -> list[str]:
        """The cameras a click in `camera` names: it and the other camera of the pair."""
        other = [c for c in self.pair if c != camera]
        return [camera] + other[:1]

    def _propose(self, det, labels, calibration, cam, frame, x, y, strand, stripe) -> pd.DataFrame:
        """The clicked point and the rest of its strand in the naming cameras (LABELS rows, NaN: not visible).

        Runs in a worker: it reads only what it is given and the session's fixed settings.
        """
        from hairlab.labels import propose_strand

        st = self.state
        rows = propose_strand(det, calibration, stripe_colors=st.colors, strand=strand, stripe=stripe, camera=cam,
                              x=x, y=y, spacing=st.config.hair.stripe_spacing, labels=labels, frame=frame,
                              tolerance=0.5)
        keep = self.pair_for(cam)
        rows = rows[rows.camera.isin(keep)].copy()
        clicked = (rows.camera == cam) & (rows.stripe == stripe)
        rows.loc[clicked, ["x", "y"]] = [x, y]  # the user's click, as snapped: always theirs
        rows["frame"] = frame
        # what the user already decided stays as it is
        decided = {c: st.status(c) for c in keep}
        fresh = np.array([(s, int(j)) not in decided[c] for c, s, j in zip(rows.camera, rows.strand, rows.stripe)],
                         bool)
        return rows[fresh | clicked.to_numpy()].reset_index(drop=True)

    def do_accept(self):
        props = self.proposals
        if props is None or not len(props):
            self.say("no proposed names to accept (click a stripe first)")
            return None
        n, hidden = int(props.x.notna().sum()), int(props.x.isna().sum())
        strand = props.strand.iloc[0]
        cams = ", ".join(pd.unique(props.camera))
        self.state.name_many(props, what=f"name {strand} in {cams} ({n} names, {hidden} not visible)")
        for r in props.itertuples():
            self._remember(r.camera, r.strand, r.stripe)
        self._clear_proposals()
        if self.target is None or self.target[0] == strand:  # a target the user chose meanwhile stays
            self._advance(props.camera.iloc[0])
        self.say(f"named {strand} in {cams}: {n} names, {hidden} not visible; next: {self.target_text()}")
        return n

    def do_discard(self):
        if self.proposals is not None:
            self._clear_proposals()
            self.say("discarded the proposed names")
        else:
            self.select(None)

    def _clear_proposals(self):
        self.proposals = None
        show_proposals(self.viewer, None)
        self.changed.emit()

    def _advance(self, cam: str) -> None:
        """The target goes to the next point left to do: another strand's root first."""
        self.set_target(self._next_target(cam, self.target))

    def _next_target(self, cam: str, current, proposed: pd.DataFrame | None = None):
        st = self.state
        todo = [p for c in self.pair_for(cam) for p in _left(st, c)]
        if proposed is not None:  # as if these were accepted
            todo = [p for p in todo if p[0] != proposed.strand.iloc[0]]
        roots = [p for p in todo if p[1] == 0 and p[0] != (current or ("", 0))[0]]
        return roots[0] if roots else (todo[0] if todo else None)

    def upcoming(self):
        """What the next click names: the target, or, with names proposed, the target after them (the dock
        says so)."""
        if self.proposals is None or not len(self.proposals):
            return self.target
        if self.target is not None and self.target[0] != self.proposals.strand.iloc[0]:
            return self.target
        return self._next_target(self.proposals.camera.iloc[0], self.target, self.proposals)

    def _remember(self, camera, strand, stripe) -> None:
        recent = ui(self.viewer)["recent"]
        recent.append((camera, strand, int(stripe)))
        del recent[:-24]

    def do_not_visible(self):
        hover = self._pick(self.viewer.cursor.position, kinds=("proposals",))
        if hover is not None and self.proposals is not None:
            i = hover["index"]
            self.proposals.loc[i, ["x", "y"]] = np.nan
            show_proposals(self.viewer, self.proposals)
            r = self.proposals.loc[i]
            self.say(f"{r.strand}:{r.stripe} proposed as not visible in {r.camera}")
            return r
        cam = self._camera_under_cursor() or (self.selected or {}).get("camera")
        point = (self.selected["strand"], self.selected["stripe"]) if self.selected and \
            self.selected.get("kind") == "names" else self.target
        if cam is None or point is None:
            self.say("put the cursor over a camera to mark the target not visible there")
            return None
        self.state.mark_not_visible(cam, *point)
        self._remember(cam, *point)
        self.say(f"{point[0]}:{point[1]} not visible in {cam}")
        if point == self.target:
            self._advance(cam)
        return point

    def do_rest_not_visible(self):
        cam = self._camera_under_cursor()
        cams = [cam] if cam else list(self.pair)
        st = self.state
        rows = [{"camera": c, "frame": st.naming_frame(), "strand": s, "stripe": j, "x": np.nan, "y": np.nan}
                for c in cams for s, j in _left(st, c)
                if not (self.proposals is not None and s == self.proposals.strand.iloc[0])]
        if not rows:
            self.say(f"nothing left to name in {' and '.join(cams)}")
            return 0
        st.name_many(pd.DataFrame(rows), what=f"the {len(rows)} points left in {' and '.join(cams)} not visible")
        self.set_target(None if not any(_left(st, c) for c in cams) else self.target)
        self.say(f"{len(rows)} points left in {' and '.join(cams)} marked not visible (Ctrl+Z takes them back)")
        return len(rows)

    # -- selection, corrections ------------------------------------------------------------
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
        _, _, kind, layer, i = best
        if kind == "proposals":
            rows = self.proposals[self.proposals.x.notna()]
            r = rows.iloc[i]
            return {"kind": kind, "index": rows.index[i], "camera": r.camera, "frame": int(r.frame),
                    "strand": r.strand, "stripe": int(r.stripe), "x": float(r.x), "y": float(r.y)}
        f = layer.features.iloc[i]
        cam, x, y = camera_at(self.viewer, layer.data[i])
        return {"kind": kind, "index": i, "camera": str(f.camera), "frame": int(round(layer.data[i, 0])),
                "strand": str(f.strand), "stripe": int(f.stripe), "x": x, "y": y,
                "status": str(f.status) if "status" in f else "labelled"}

    def select(self, item: dict | None) -> None:
        self.selected = item
        show_selection(self.viewer, [] if item is None else
                       [(item["camera"], item["frame"], item["x"], item["y"])])
        self.later(lambda: update_text(self.viewer), key="texts")  # the selected point's name comes first
        if item is not None:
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
        self.select({**item, "x": x, "y": y, "kind": "proposals" if item["kind"] == "proposals" else item["kind"]})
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
        if moved:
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

        def job(corrections):
            tracks, frames = st.retrack(corrections)
            return tracks, frames, tracks_payload(tracks, lay, st.points, st.colors)

        self.worker = create_worker(job, st.corrections)
        self.worker.returned.connect(lambda out: self._retracked(out, t0))
        self.worker.errored.connect(self._retrack_failed)
        self.worker.start()

    def _retracked(self, out, t0) -> None:
        tracks, frames, payload = out
        self.state.set_tracks(tracks, frames, payload)
        span = "all frames" if frames is None else (f"frames {frames.start}-{frames.stop - 1}" if len(frames)
                                                    else "nothing changed")
        self.say(f"retracked {span} in {(time.perf_counter() - t0) * 1000:.0f} ms and saved the tracks; "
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


def _left(state, camera: str) -> list[tuple[str, int]]:
    """Points of `camera` neither named nor marked not visible, in strand order."""
    done = state.status(camera)
    return [p for p in state.points if p not in done]


# -- widgets -----------------------------------------------------------------------------------
class _SessionWidget(QWidget):
    """A widget over the viewer's :class:`Controller`."""

    def __init__(self, napari_viewer):
        super().__init__()
        self.viewer = napari_viewer
        self.ctl = controller_for(napari_viewer)
        self.status = QLabel(_NO_SESSION if self.ctl.state is None else "")
        self.status.setWordWrap(True)
        self.ctl.message.connect(self.status.setText)
        self._dirty = False
        self.ctl.changed.connect(self._refresh_soon)

    @property
    def state(self):
        return self.ctl.bind()

    def _refresh_soon(self) -> None:
        # one refresh per turn of the event loop, after the edit that asked for it
        if not self._dirty:
            self._dirty = True
            QTimer.singleShot(0, self._refresh_now)

    def _refresh_now(self) -> None:
        self._dirty = False
        self._refresh()

    def _refresh(self) -> None:  # subclasses show the controller's state here
        pass

    def _button(self, text: str, action: str) -> QPushButton:
        key = KEYS[action][0]
        b = QPushButton(f"{text}  [{key}]")
        b.setToolTip(KEYS[action][1])
        b.clicked.connect(lambda: (self.ctl.act(action), self._focus_canvas()))
        return b

    def _focus_canvas(self) -> None:
        # keys reach napari's key bindings from the canvas: give it the focus back after a button
        from qtpy.QtOpenGLWidgets import QOpenGLWidget

        canvas = self.window().findChild(QOpenGLWidget)
        if canvas is not None:
            canvas.setFocus()


class NamingWidget(_SessionWidget):
    """Name first-frame points: click a stripe, check the proposed rest of its strand, Enter."""

    def __init__(self, napari_viewer):
        super().__init__(napari_viewer)
        self.active = QPushButton("Name points by clicking")
        self.active.setCheckable(True)
        self.active.toggled.connect(self.ctl.set_naming)
        self.target = QLabel("")
        self.target.setWordWrap(True)
        self.cam_a, self.cam_b = QComboBox(), QComboBox()
        for c in (self.cam_a, self.cam_b):
            c.currentTextChanged.connect(self._pair_changed)
        self.counts = QLabel("")
        self.counts.setWordWrap(True)
        self.todo = QListWidget()
        self.todo.itemClicked.connect(lambda item: self.ctl.set_target(_parse_point(item.text())))
        pair = QHBoxLayout()
        pair.addWidget(QLabel("name in"))
        pair.addWidget(self.cam_a)
        pair.addWidget(QLabel("and"))
        pair.addWidget(self.cam_b)
        hint = QLabel("Click the target stripe in either camera: hairlab proposes the rest of its strand in both "
                      "(magenta rings). Enter accepts; drag a ring to fix it; H over a ring: not visible there.")
        hint.setWordWrap(True)
        layout = QVBoxLayout(self)
        layout.addWidget(self.active)
        layout.addWidget(hint)
        layout.addLayout(pair)
        layout.addWidget(self.target)
        for pair in ((("Accept", "accept"), ("Not visible", "not_visible")), (("Undo", "undo"), ("Redo", "redo"))):
            row = QHBoxLayout()
            for text, action in pair:
                row.addWidget(self._button(text, action))
            layout.addLayout(row)
        layout.addWidget(self.counts)
        layout.addWidget(QLabel("left to do in the first camera (click one to make it the target):"))
        layout.addWidget(self.todo)
        layout.addWidget(self.status)
        self._filling = False
        self._refresh()

    def _pair_changed(self, *_):
        if not self._filling and self.ctl.state is not None:
            self.ctl.pair = [self.cam_a.currentText(), self.cam_b.currentText()]
            self._refresh()

    def _refresh(self) -> None:
        st = self.ctl.state
        if st is None:
            return
        self._filling = True
        for box, cam in ((self.cam_a, 0), (self.cam_b, 1)):
            if box.count() != len(st.cameras):
                box.clear()
                box.addItems(st.cameras)
            if len(self.ctl.pair) > cam:
                box.setCurrentText(self.ctl.pair[cam])
        self._filling = False
        up = self.ctl.upcoming()
        text = f"target: <b>{self.ctl.target_text()}</b>" if self.ctl.target else "target: none, every point is done"
        if up is not None and up != self.ctl.target:
            text += f"; a click on another strand accepts the proposed names and names <b>{up[0]}:{up[1]}</b>"
        self.target.setText(text)
        lines = []
        for c in st.cameras:
            named, hidden, total = st.progress(c)
            if named or hidden or c in self.ctl.pair:
                done = " ✓" if named + hidden == total else ""
                lines.append(f"{c}: {named} named + {hidden} not visible = {named + hidden}/{total}{done}")
        complete = st.complete_cameras()
        lines.append(f"<b>{' and '.join(complete[:2])} complete: Run track</b>" if len(complete) >= 2 else
                     f"{len(complete)} of the 2 cameras needed complete")
        self.counts.setText("<br>".join(lines))
        first = self.ctl.pair[0] if self.ctl.pair else None
        if first:
            self.todo.clear()
            self.todo.addItems([f"{s}:{j} ({st.colors[s][j]})" for s, j in _left(st, first)])


def _parse_point(text: str) -> tuple[str, int]:
    s, rest = text.split(":", 1)
    return s, int(rest.split()[0])


class ReviewWidget(_SessionWidget):
    """The ranked review list; N goes to the next problem: its frame, its camera, the point selected."""

    COLUMNS = ("camera", "frame", "point", "reason", "score")

    def __init__(self, napari_viewer):
        super().__init__(napari_viewer)
        self.table = QTableWidget(0, len(self.COLUMNS))
        self.table.setHorizontalHeaderLabels(self.COLUMNS)
        self.table.setSelectionBehavior(QAbstractItemView.SelectRows)
        self.table.setEditTriggers(QAbstractItemView.NoEditTriggers)
        self.table.cellDoubleClicked.connect(lambda r, c: self.go_to(r))
        self.table.verticalHeader().setVisible(False)
        self.table.horizontalHeader().setSectionResizeMode(QHeaderView.ResizeToContents)
        self.table.horizontalHeader().setStretchLastSection(True)
        row = QHBoxLayout()
        row.addWidget(self._button("Previous", "previous_problem"))
        row.addWidget(self._button("Next problem", "next_problem"))
        layout = QVBoxLayout(self)
        layout.addLayout(row)
        layout.addWidget(self.table)
        layout.addWidget(self.status)
        self._bound = None
        self._refresh()

    @property
    def current(self) -> int:
        return self.ctl.review_index

    def _refresh(self) -> None:
        st = self.ctl.state
        if st is not None and st is not self._bound:
            self._bound = st
            st.review_changed.connect(self._fill)
            self._fill()
        if self.ctl.review_index >= 0:
            self.table.selectRow(self.ctl.review_index)

    def _fill(self) -> None:
        rev = self.ctl.state.review
        self.ctl.review_index = -1
        shown = rev.head(500)
        self.table.setRowCount(len(shown))
        for i, r in enumerate(shown.itertuples(index=False)):
            for j, v in enumerate((r.camera, r.frame, f"{r.strand}:{r.stripe}", r.reason, f"{r.score:.1f}")):
                self.table.setItem(i, j, QTableWidgetItem(str(v)))
        more = f" (first 500 of {len(rev)})" if len(rev) > 500 else ""
        self.status.setText(f"{len(rev)} points to look at{more}" if len(rev) else
                            "nothing to review (run track, triangulate and review)")

    def next_problem(self) -> dict | None:
        return self.ctl.act("next_problem")

    def go_to(self, i: int) -> dict | None:
        return self.ctl.go_to_problem(i) if self.ctl.bind() is not None else None


class CorrectionWidget(_SessionWidget):
    """Drag a tracked point onto its stripe (Shift: exactly where dropped), or mark it lost; hairlab retracks."""

    def __init__(self, napari_viewer):
        super().__init__(napari_viewer)
        how = QLabel("Drag any point in any camera: it lands on a stripe of its dye near the drop, or where you "
                     "drop it (Shift: always exactly there). Click a point to select it; L marks it lost; "
                     "Ctrl+Z undoes. Tracks are redone from the correction and saved.")
        how.setWordWrap(True)
        self.busy = QProgressBar()
        self.busy.setRange(0, 1)
        self.busy.setTextVisible(False)
        self.ctl.busy.connect(lambda on: self.busy.setRange(0, 0 if on else 1))
        row = QHBoxLayout()
        for text, action in (("Mark lost", "mark_lost"), ("Undo", "undo"), ("Redo", "redo")):
            row.addWidget(self._button(text, action))
        layout = QVBoxLayout(self)
        layout.addWidget(how)
        layout.addLayout(row)
        layout.addWidget(self.busy)
        layout.addWidget(self.status)
        layout.addStretch(1)

    @property
    def worker(self):
        return self.ctl.worker

    def mark_lost(self):
        return self.ctl.act("mark_lost")


class _Progress(QObject):
    """Carries progress from the worker thread to the UI thread (a queued Qt signal)."""

    step = Signal(str, float)


STAGES = tuple(stage.name for stage in registry.STAGES)


def run_stages(session, stages, report=lambda stage, fraction: None):
    """Run hairlab's pipeline `stages` in order on `session`; `report(stage, fraction)` as they go."""
    for i, stage in enumerate(stages):
        report(stage, i / len(stages))
        kwargs = {}
        if stage == "detect":
            kwargs["on_progress"] = lambda d, t, i=i: report(stage, (i + d / t) / len(stages))
        registry.stage(stage).run(session, **kwargs)
    report("done", 1.0)


def models_stale(state) -> bool:
    """True if the detector has not yet learnt its colour models from the current names."""
    from hairlab.pipeline import color_models_stale

    return color_models_stale(state.session)


class PipelineWidget(_SessionWidget):
    """Run pipeline stages in a worker thread, with a progress bar; the layers update when done."""

    def __init__(self, napari_viewer):
        super().__init__(napari_viewer)
        self.checks = {s: QCheckBox(s) for s in STAGES}
        for s in ("track", "triangulate", "review"):
            self.checks[s].setChecked(True)
        self.run_button = QPushButton("Run")
        self.run_button.clicked.connect(self.run)
        self.bar = QProgressBar()
        self.bar.setRange(0, 100)
        self.worker = None
        self._progress = _Progress()
        self._progress.step.connect(self._on_step)
        grid = QVBoxLayout()
        for pair in (STAGES[:3], STAGES[3:]):
            row = QHBoxLayout()
            for s in pair:
                row.addWidget(self.checks[s])
            grid.addLayout(row)
        layout = QVBoxLayout(self)
        layout.addLayout(grid)
        layout.addWidget(self.run_button)
        layout.addWidget(self.bar)
        layout.addWidget(self.status)
        layout.addStretch(1)
        self._bound = None
        self._refresh()

    def _refresh(self) -> None:
        st = self.ctl.state
        if st is not None and st is not self._bound:
            self._bound = st
            if st.detections() is None:
                self.checks["detect"].setChecked(True)

    def stages(self) -> list[str]:
        return [s for s in STAGES if self.checks[s].isChecked()]

    def run(self):
        """Start the checked stages in a worker thread (saving the edits first, since tracking reads them)."""
        from napari.qt.threading import create_worker

        st = self.ctl.bind()
        if st is None:
            self.status.setText(_NO_SESSION)
            return None
        if self.worker is not None:
            return None
        stages = self.stages()
        if not stages:
            self.status.setText("check at least one stage")
            return None
        needs_names = [s for s in stages if s != "detect"]
        if needs_names and not len(st.labels):
            self.status.setText("no names yet: name the first-frame points of two cameras (Name tab) before "
                                f"{needs_names[0]}; detect runs without them")
            return None
        if needs_names and not st.saved:
            st.save()
        if "track" in stages and "detect" not in stages and models_stale(st):
            stages = ["detect", *stages]  # the default detector learns each camera's colours from the names
            self.checks["detect"].setChecked(True)
        self.run_button.setEnabled(False)
        self.bar.setValue(0)
        self._ran = stages
        self.worker = create_worker(_run_and_load, st.root, stages, self._progress.step.emit,
                                    layout_of(self.viewer), st.points, st.colors)
        self.worker.returned.connect(self._done)
        self.worker.errored.connect(self._failed)
        self.worker.start()
        return self.worker

    def _on_step(self, stage: str, fraction: float) -> None:
        self.bar.setValue(int(round(100 * fraction)))
        self.status.setText("finished" if stage == "done" else f"running {stage}")

    def _done(self, loaded) -> None:
        self.worker = None
        self.run_button.setEnabled(True)
        st = self.ctl.state
        st.take_outputs(*loaded)
        if "detect" in self._ran:
            _new_color_models(self.viewer, st)
        self.status.setText(f"finished: {', '.join(self._ran)}")

    def _failed(self, exc) -> None:
        self.worker = None
        self.run_button.setEnabled(True)
        self.bar.setValue(0)
        self.status.setText(f"failed: {_one_line(exc)}")


def _run_and_load(root, stages, report, layout, points, colors):
    """Run `stages`, read back what the plugin shows and convert it for the layers (off the UI thread)."""
    from hairlab.session import Session

    from ._state import read_review, read_tracks

    run_stages(root, stages, report)
    s = Session(root)
    tracks = read_tracks(s)
    payload = tracks_payload(tracks, layout, points, colors) if tracks is not None else None
    return tracks, read_review(s), payload


def _new_color_models(viewer, state) -> None:
    """The stripes layer shows the regions of the colour models detection just learnt."""
    from ._reader import saved_color_models

    layer = layers_of(viewer).get("stripes")
    if layer is None:
        return
    models = saved_color_models(state.session)
    for level in levels(layer):
        level.clear()
        for cam, src in zip(state.cameras, level.sources):
            src.color_model = models.get(cam)
            src.clear()
    layer.refresh()


class SaveWidget(_SessionWidget):
    """Write the names, "not visible" marks and corrections to the session's files."""

    def __init__(self, napari_viewer):
        super().__init__(napari_viewer)
        self.button = self._button("Save names and corrections", "save")
        layout = QVBoxLayout(self)
        layout.addWidget(self.button)
        layout.addWidget(self.status)
        layout.addStretch(1)
        self._bound = None
        self._refresh()

    def _refresh(self) -> None:
        st = self.ctl.state
        if st is not None and st is not self._bound:
            self._bound = st
            st.saved_changed.connect(self._show)
            self._show(st.saved)
            if st.recovered:
                self.status.setText(f"recovered unsaved edits from {st.autosave_dir}; Save keeps them")

    def _show(self, saved: bool) -> None:
        st = self.ctl.state
        self.status.setText(f"saved: {st.session.labels_path.name} ({len(st.labels)} names), "
                            f"{st.session.corrections_path.name} ({len(st.corrections)} corrections)" if saved else
                            f"unsaved edits (autosaved in {st.autosave_dir.relative_to(st.root)}); Ctrl+S saves")

    def save(self) -> list[Path]:
        return self.ctl.act("save") or []


def view3d_command(session: Path, frame: int, color_by: str = "dye") -> list[str]:
    """The ``hairlab view`` command that opens the 3D view of `session` at `frame`."""
    return [sys.executable, "-m", "hairlab.cli", "view", str(session), "--frame", str(int(frame)),
            "--color-by", color_by]


class View3DWidget(QWidget):
    """A button that opens hairlab's pyvista 3D view at napari's current frame, in its own process."""

    def __init__(self, napari_viewer):
        super().__init__()
        self.viewer = napari_viewer
        self.process: subprocess.Popen | None = None
        self.color_by = QComboBox()
        self.color_by.addItems(["dye", "status", "error"])
        self.button = QPushButton("Open 3D view at this frame")
        self.button.clicked.connect(self.open_view)
        self.status = QLabel("")
        self.status.setWordWrap(True)
        row = QHBoxLayout()
        row.addWidget(QLabel("colour by"))
        row.addWidget(self.color_by)
        layout = QVBoxLayout(self)
        layout.addLayout(row)
        layout.addWidget(self.button)
        layout.addWidget(self.status)
        layout.addStretch(1)

    def open_view(self) -> list[str] | None:
        session = session_of(self.viewer)
        if session is None:
            self.status.setText(_NO_SESSION)
            return None
        frame = int(self.viewer.dims.current_step[0]) if self.viewer.dims.ndim else 0
        if not (session / "output" / "points3d.parquet").exists():
            self.status.setText("no 3D points yet: run triangulate first")
            return None
        cmd = view3d_command(session, frame, self.color_by.currentText())
        self.process = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        self.status.setText(f"3D view of frame {frame} opening")
        return cmd


_SWATCH = {"tracked": "●", "yours": "◆", "low": "●", "predicted": "○", "proposed": "○", "selected": "◎"}
_SWATCH_COLOR = {"tracked": "#d22", "yours": "#2a4", "low": "#f80", "predicted": "#36f", "proposed": "#f0f",
                 "selected": "#fc0"}


class HelpWidget(QWidget):
    """The keys (as bound now) and what the marks on the points mean."""

    def __init__(self, napari_viewer=None):
        super().__init__()
        from napari.utils.action_manager import action_manager

        rows = "".join(f"<tr><td><b>{', '.join(str(k) for k in action_manager._shortcuts.get('napari-hairlab:' + a, [])) or KEYS[a][0]}"
                       f"</b></td><td>{what}</td></tr>" for a, (_, what) in KEYS.items())
        marks = "".join(f"<tr><td><span style='color:{_SWATCH_COLOR[k]}; font-size:16px'>{_SWATCH[k]}</span></td>"
                        f"<td>{what} ({ring} ring)</td></tr>" for k, (what, _, ring) in MARKS.items())
        text = QLabel(f"<p>Keys work with the cursor over the canvas; rebind them in Preferences &gt; Shortcuts "
                      f"(napari-hairlab).</p><table>{rows}</table><p>Drag a point to move it; Shift+drag places it "
                      f"exactly. Arrows also step frames.</p><p><b>Marks</b> (the fill is the dye)</p>"
                      f"<table>{marks}</table>")
        text.setWordWrap(True)
        layout = QVBoxLayout(self)
        layout.addWidget(text)
        layout.addStretch(1)


class HairlabWidget(QTabWidget):
    """Every hairlab widget as a tab of one dock: Name, Review, Correct, Run, Save, 3D, Help."""

    def __init__(self, napari_viewer):
        super().__init__()
        self.viewer = napari_viewer
        self.ctl = controller_for(napari_viewer)
        self.naming = NamingWidget(napari_viewer)
        self.review = ReviewWidget(napari_viewer)
        self.correction = CorrectionWidget(napari_viewer)
        self.pipeline = PipelineWidget(napari_viewer)
        self.saving = SaveWidget(napari_viewer)
        self.view3d = View3DWidget(napari_viewer)
        self.help = HelpWidget(napari_viewer)
        for w, title in ((self.naming, "Name"), (self.review, "Review"), (self.correction, "Correct"),
                         (self.pipeline, "Run"), (self.saving, "Save"), (self.view3d, "3D"), (self.help, "Keys")):
            self.addTab(w, title)
        self.setMinimumWidth(380)
        self.setMaximumWidth(480)  # the cameras need the room
        self._fitting = True  # until the user moves the view, every canvas resize refits the grid
        napari_viewer.canvas.events.size.connect(self._refit)
        QTimer.singleShot(0, self._first_view)

    def _refit(self, *_):
        if self._fitting and self.ctl.state is not None:
            self._fit()

    def _fit(self) -> None:
        """The opening view: the two cameras being named side by side while naming, else every camera."""
        if self.ctl.naming and self.ctl.pair:
            zoom_to_camera(self.viewer, self.ctl.pair)
        else:
            zoom_to_grid(self.viewer)

    def _first_view(self) -> None:
        """Fit every camera into the canvas beside the dock, at frame 0; an unnamed session starts naming."""
        st = self.ctl.bind()
        if st is None:
            return
        self._fit()
        self.viewer.dims.set_current_step(0, st.naming_frame())
        QTimer.singleShot(1500, lambda: setattr(self, "_fitting", False))
        self.ctl.pan_zoom_everywhere()
        if not len(st.labels) and st.tracks is None:
            self.setCurrentWidget(self.naming)
            self.naming.active.setChecked(True)
            self.ctl.say("new session: click stripe 0 of a strand in any camera; hairlab proposes the rest, Enter "
                         "accepts (Keys tab: every key)")
