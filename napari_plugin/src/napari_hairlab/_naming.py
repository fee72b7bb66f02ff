"""Naming the first frame on the canvas: the target, a click that names it and proposes the rest of its
strand (in a worker), accepting, fixing and discarding the proposed names, "not visible here".

:class:`NamingActions` is the naming half of :class:`._controller.Controller`; it keeps no
state of its own beyond the controller's (target, pair, proposals).
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from hairlab.labels import next_unnamed

from ._layers import camera_at, show_proposals, show_selection, ui, zoom_to_camera

__all__ = ["NamingActions", "points_left"]

_NO_SESSION = "open a hairlab session first (File > Open Folder, or File > Open Sample > hairlab)"


def _one_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return text[0] if text else type(exc).__name__


def points_left(state, camera: str) -> list[tuple[str, int]]:
    """Points of `camera` neither named nor marked not visible, in strand order."""
    done = state.status(camera)
    return [p for p in state.points if p not in done]


class NamingActions:
    """Click to name, proposals, Enter / Esc, H and Shift+H, U: the naming half of the controller."""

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

    def set_target(self, target, *, chosen: bool = True) -> None:
        """What the next click names. `chosen`: the user picked it (a click names it whatever the dye);
        otherwise it came by itself, and a click on another dye of its strand names that stripe."""
        self.target = (str(target[0]), int(target[1])) if target else None
        self.target_chosen = bool(chosen and target)
        self.changed.emit()

    def _stripe_clicked(self, cam: str, frame: int, x: float, y: float, point):
        """The stripe of `point`'s strand a click names: `point` itself, unless it came by itself and the
        click is on a stripe of another dye; then the first stripe of that dye still to do, from `point`
        on. A strand whose root no naming camera sees is started where the user sees it, without a
        detour through the list."""
        if point is None or self.target_chosen and point == self.target:
            return point
        det = self.state.frame_detections(cam, frame)
        if not len(det):
            return point
        d = np.hypot(det.x.to_numpy(float) - x, det.y.to_numpy(float) - y)
        k = int(np.argmin(d))
        dyes, (strand, stripe) = self.state.colors[point[0]], point
        if d[k] > self.state.config.labels.snap_tolerance or det.color.iloc[k] == dyes[stripe]:
            return point
        done = self.state.status(cam)
        for j in [*range(stripe, len(dyes)), *range(stripe)]:
            if dyes[j] == det.color.iloc[k] and (strand, j) not in done:
                return strand, j
        return point

    # -- naming ----------------------------------------------------------------------------
    def set_naming(self, on: bool) -> None:
        self.naming = bool(on)
        if on and self.bind() is not None:
            self._find_naming_stripes()
            self.viewer.dims.set_current_step(0, self.state.naming_frame())
            self.pan_zoom_everywhere()
            if self.pair:  # the two cameras named, side by side
                zoom_to_camera(self.viewer, self.pair)
                self._zoomed = tuple(self.pair)
            self.say(f"frame {self.state.naming_frame()}: click {self.target_text()} in any camera (or the first "
                     "stripe of its strand you see); hairlab proposes the rest of the strand, Enter accepts")
        self.changed.emit()

    def _find_naming_stripes(self) -> None:
        """On a recording not detected yet, find the naming frame's stripes in a worker now, so that the
        first click proposes at once (detect, in the Pipeline tab, does every frame)."""
        from napari.qt.threading import create_worker

        st = self.state
        frame = st.naming_frame()
        if st.has_naming_detections(frame) or self._finder is not None:
            return
        self._finder = create_worker(st.naming_detections, frame)
        self._finder.finished.connect(lambda: setattr(self, "_finder", None))
        self._finder.errored.connect(lambda exc: self.say(f"could not find the stripes of frame {frame}: "
                                                          f"{_one_line(exc)}"))
        self._finder.start()

    def target_text(self) -> str:
        if self.target is None and self.pair and self.bind() is not None \
                and all(c in self.state.complete_cameras() for c in self.pair):
            return f"nothing: {' and '.join(self.pair)} are complete (Run track)"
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
            nxt = self._stripe_clicked(cam, frame, x, y, self.upcoming())
            starts_next = nxt is not None and (exact or st.snap(cam, frame, x, y, *nxt)[2])
            # a click that could also start the next strand adds to this one only where it must be
            if self._add_to_proposal(cam, frame, x, y, reach=0.25 if starts_next else 0.5):
                return cam, x, y
            if not starts_next:
                strand = self.proposals.strand.iloc[0]
                self.say(f"no stripe left in {strand} here, nor {self._point_text(nxt)} of the next strand: Enter "
                         f"accepts {strand}; pick the target in the list to name another stripe")
                return None
            self.do_accept()  # a click on the next strand goes on to it: these names stand
            self.set_target(nxt, chosen=self.target_chosen)
        if frame != st.naming_frame():
            self.say(f"names are given in frame {st.naming_frame()}, where tracking starts; this is frame {frame} "
                     "(press , to go back)")
            return None
        if not self.target:
            self.say(f"every point of {cam} is named or marked not visible")
            return None
        strand, stripe = self.target = self._stripe_clicked(cam, frame, x, y, self.target)
        if not st.has_naming_detections(frame):  # a fresh recording: its stripes are found first, in the worker
            show_selection(self.viewer, [(cam, frame, x, y)])
            self.say(f"{cam}: {strand}:{stripe}: finding the stripes of frame {frame} in every camera first (once, "
                     "a few seconds); then the rest of the strand is proposed…")
            self._start_proposal(cam, frame, x, y, strand, stripe, also=self._same_dye(cam, strand, stripe),
                                 snap=not exact)
            return cam, x, y
        sx, sy, snapped = (x, y, False) if exact else st.snap(cam, frame, x, y, strand, stripe)
        show_selection(self.viewer, [(cam, frame, sx, sy)])
        self.say(f"{cam}: {strand}:{stripe} {self._how(snapped, strand, stripe)}; proposing the rest of {strand}…")
        self._start_proposal(cam, frame, sx, sy, strand, stripe, also=self._same_dye(cam, strand, stripe))
        return cam, sx, sy

    @property
    def proposing(self) -> bool:
        """True while a worker makes the proposed names of the last click."""
        return self._proposer is not None

    def _how(self, snapped: bool, strand: str, stripe: int) -> str:
        dye = self.state.colors[strand][stripe]
        return f"({dye}) on the stripe" if snapped else \
            f"({dye}): no {dye} stripe within {self.state.config.labels.snap_tolerance:g} px, kept where clicked"

    def _same_dye(self, cam: str, strand: str, stripe: int) -> list[int]:
        """The other stripes of `strand` a click on `stripe` could be, when the target came by itself:
        those of the same dye still to do in `cam` (the dyes repeat along a strand)."""
        if self.target_chosen:
            return []
        dyes, done = self.state.colors[strand], self.state.status(cam)
        return [j for j in range(len(dyes)) if j != stripe and dyes[j] == dyes[stripe] and (strand, j) not in done]

    def _start_proposal(self, cam, frame, x, y, strand, stripe, *, also=(), snap: bool = False) -> None:
        """Propose the rest of `strand` from a click at (`x`, `y`) in `cam` in a worker; `snap`: the click
        is snapped there (once the frame's stripes are found)."""
        from napari.qt.threading import create_worker

        st = self.state
        labels, calib = st.labels, st.session.calibration

        def job():
            nonlocal x, y
            det = st.naming_detections(frame)  # at once from the table; detected first on a fresh recording
            if snap:
                x, y, _ = st.snap(cam, frame, x, y, strand, stripe)
            # the click is the stripe as which the most cameras see it (as another stripe of its dye, the
            # chain puts it where few cameras agree), then the one whose proposal names the most; on a tie
            # the one further from the root: nothing found rootward of it, so the stripes there are hidden
            best = None
            for j in sorted((stripe, *also)):
                rows = self._propose(det, labels, calib, cam, frame, x, y, strand, j)
                seen = rows[rows.x.notna()]
                clicked = seen[(seen.camera == cam) & (seen.stripe == j)]
                score = (int(clicked.support.max()) if len(clicked) else 0, len(seen))
                if best is None or score >= best[2]:
                    best = (j, rows, score)
            return best[:2]

        self._proposer = create_worker(job)
        self._proposer.returned.connect(lambda out: self._in_one_update(self._proposed, cam, strand, out))
        self._proposer.errored.connect(lambda exc: (self.say(f"no proposal: {_one_line(exc)}"), self._proposal_done()))
        self._proposer.start()

    def _proposal_done(self) -> None:
        self._proposer = None

    def _proposed(self, cam, strand, out) -> None:
        stripe, rows = out
        self._proposal_done()
        if self.target is not None and self.target[0] == strand:
            self.target = (strand, stripe)  # the stripe the click turned out to be
        self._remember(cam, strand, stripe)
        seen = rows[rows.x.notna()]
        if len(seen) == 1 and "named" in {v for (s, _), v in self.state.status(cam).items() if s == strand}:
            # a click that completes a named strand and finds nothing more: nothing to review, it names
            self.state.name_many(seen, what=f"name {strand}:{stripe} in {cam}")
            show_selection(self.viewer, [])
            self._clear_proposals()
            if self.target == (strand, stripe):
                self._advance(cam)
            self.say(f"named {strand}:{stripe} in {cam} (nothing more of {strand} found); next: {self.target_text()}")
            return
        self.proposals = rows
        show_proposals(self.viewer, rows)
        show_selection(self.viewer, [])
        n, hidden = int(rows.x.notna().sum()), int(rows.x.isna().sum())
        unringed = f"; its {hidden} unringed stripes are taken as not visible" if hidden else ""
        self.say(f"{strand}:{stripe} and {n - 1} more names of {strand} proposed in {' and '.join(self.pair_for(cam))}"
                 f"{unringed}: Enter (or a click on the next strand) accepts; drag a ring to fix it, H over it: not "
                 "visible, a click on an unringed stripe of it adds it; Esc discards")
        self.changed.emit()

    def _add_to_proposal(self, cam: str, frame: int, x: float, y: float, *, reach: float = 0.5) -> bool:
        """A click on a stripe the proposal left unnamed in `cam` names it; False if the click is not about it."""
        from hairlab.labels import stripe_at_click

        props = self.proposals
        mine = props[props.camera == cam]
        if not len(mine):
            return False
        strand = str(mine.strand.iloc[0])
        hit = stripe_at_click(x, y, mine, self.state.frame_detections(cam, frame), dyes=self.state.colors[strand],
                              tolerance=self.state.config.labels.snap_tolerance, reach=reach)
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
            had = self.selected is not None
            self.select(None)
            self.say("selection cleared" if had else "nothing to discard")

    def _clear_proposals(self):
        self.proposals = None
        show_proposals(self.viewer, None)
        self.changed.emit()

    def _advance(self, cam: str) -> None:
        """The target goes to the next point left to do: another strand's root first."""
        self.set_target(self._next_target(cam, self.target), chosen=False)

    def _next_target(self, cam: str, current, proposed: pd.DataFrame | None = None):
        st = self.state
        todo = [p for c in self.pair_for(cam) for p in points_left(st, c)]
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
                for c in cams for s, j in points_left(st, c)
                if not (self.proposals is not None and s == self.proposals.strand.iloc[0])]
        if not rows:
            self.say(f"nothing left to name in {' and '.join(cams)}")
            return 0
        st.name_many(pd.DataFrame(rows), what=f"the {len(rows)} points left in {' and '.join(cams)} not visible")
        self.set_target(None if not any(points_left(st, c) for c in cams) else self.target, chosen=self.target_chosen)
        self.say(f"{len(rows)} points left in {' and '.join(cams)} marked not visible (Ctrl+Z takes them back)")
        return len(rows)

    # -- selection, corrections ------------------------------------------------------------
