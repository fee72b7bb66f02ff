"""The napari plugin's 3D-view button, driven in a real viewer under a virtual display."""

import subprocess

import pytest

napari = pytest.importorskip("napari")


def test_button_opens_the_3d_view_at_the_current_frame(make_napari_viewer, ran_capture, monkeypatch, tmp_path):
    from napari_hairlab._widgets import View3DWidget

    calls = []

    class FakePopen:
        def __init__(self, cmd, **kw):
            calls.append(cmd)

    viewer = make_napari_viewer()
    viewer.open(str(ran_capture["session"]), plugin="napari-hairlab")
    widget = View3DWidget(viewer)
    monkeypatch.setattr(subprocess, "Popen", FakePopen)
    viewer.dims.set_current_step(0, 7)
    widget.color_by.setCurrentText("status")
    cmd = widget.open_view()
    assert calls == [cmd]
    assert cmd[-5:] == [str(ran_capture["session"]), "--frame", "7", "--color-by", "status"]
    assert "frame 7" in widget.status.text()
    # the command it builds does render that frame (off-screen here)
    monkeypatch.undo()
    out = tmp_path / "v.png"
    r = subprocess.run(cmd + ["--screenshot", str(out), "--size", "640x360"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert out.stat().st_size > 10_000


def test_button_without_a_session_says_so(make_napari_viewer):
    from napari_hairlab._widgets import View3DWidget

    widget = View3DWidget(make_napari_viewer())
    assert widget.open_view() is None and "open a hairlab session" in widget.status.text()
