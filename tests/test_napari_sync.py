"""The Sync dock: the estimate runs in hairlab's worker process with progress, the result is shown, Apply writes it."""

import os
import threading
import tomllib
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

napari = pytest.importorskip("napari")

from hairlab.synth import SynthOptions, synthesize  # noqa: E402


def _fake_sync(session, *, progress=None, **kw):
    """hairlab.sync.sync_session's stand-in (the estimate itself is tested in test_sync.py; here: where it
    runs, what the dock shows): says where it ran, reports progress, returns offsets."""
    import hairlab.sync

    (Path(session) / "ran_in.txt").write_text(f"{os.getpid()} {threading.current_thread() is threading.main_thread()}")
    for i in range(1, 4):
        progress(i, 3)
    grid = np.linspace(-2, 2, 9)
    curves = pd.DataFrame({"camera": "cam1", "offset": grid, "error": np.abs(grid) + 0.3, "kind": "coarse"})
    return hairlab.sync.SyncResult("cam0", {"cam0": 0.0, "cam1": 1.25, "cam2": -0.5},
                                   {"cam0": 0.0, "cam1": 0.01, "cam2": 0.02}, pd.DataFrame(), curves)


@pytest.mark.parametrize("in_process", [True, False], ids=["worker process", "thread"])
def test_sync_dock_runs_off_the_ui_thread_and_writes_the_offsets(make_napari_viewer, tmp_path, monkeypatch,
                                                                 in_process):
    import hairlab.sync
    from napari_hairlab import _testing as T
    from napari_hairlab import _worker
    from napari_hairlab._sync import SyncWidget

    paths = synthesize(tmp_path, SynthOptions(frames=2, size=(320, 180), cameras=3, seed=1), progress=False)
    monkeypatch.setattr(hairlab.sync, "sync_session", _fake_sync)
    monkeypatch.setattr(_worker, "enabled", in_process)
    viewer = make_napari_viewer()
    viewer.add_points(np.zeros((0, 3)), metadata={"hairlab_session": str(paths["session"])})
    dock = SyncWidget(viewer)
    viewer.window.add_dock_widget(dock, name="Sync")
    dock.start()
    assert T.wait_until(lambda: dock.result is not None and dock.worker is None, 60)
    pid, main_thread = (paths["session"] / "ran_in.txt").read_text().split()
    assert (int(pid) != os.getpid()) == in_process and main_thread == str(in_process)  # never napari's UI thread
    assert dock.progress.value() == 3 and dock.progress.maximum() == 3
    assert dock.table.item(1, 0).text() == "+1.250" and dock.table.item(2, 1).text() == "0.020"
    assert dock.plot.pixmap() is not None and dock.plot.pixmap().width() > 100
    assert dock.apply.isEnabled()
    dock.write()
    offsets = tomllib.loads((paths["session"] / "hairlab.toml").read_text())["capture"]["offsets"]
    assert offsets == {"cam1": 1.25, "cam2": -0.5}
    assert "written" in dock.status.text()


def test_sync_dock_without_a_session_says_so(make_napari_viewer):
    from napari_hairlab._sync import SyncWidget

    dock = SyncWidget(make_napari_viewer())
    dock.start()
    assert "open a hairlab session" in dock.status.text() and dock.worker is None
