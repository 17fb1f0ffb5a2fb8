"""Fixtures of the napari GUI tests (pytest-qt + napari's make_napari_viewer)."""

import os

import numpy as np
import pytest

pytest.importorskip("napari")
pytest.importorskip("pytestqt")

import wellcomposed as wc  # noqa: E402

WIDGET = ("wellcomposed", "Well-composed repair")


@pytest.fixture(scope="session", autouse=True)
def warm_kernels():
    """Compile / load every kernel the widget uses ONCE, outside any wall-clock wait: the GUI
    tests' timeouts then only cover the work itself, never numba compilation (issue 10)."""
    from wellcomposed.napari._model import COMMON_DTYPES, warm_up

    warm_up(dtypes=COMMON_DTYPES)
    try:
        from wellcomposed.napari._layers import warm_display
        from wellcomposed.napari._workers import Warmer

        warm_display()  # napari's own kernel for the changed-voxels layer

        Warmer._done.set()  # the widget's own background warm-up has nothing left to do
    except ImportError:  # pragma: no cover - no Qt
        pass


@pytest.fixture
def viewer(make_napari_viewer):
    return make_napari_viewer()


@pytest.fixture
def widget(viewer):
    _, w = viewer.window.add_plugin_dock_widget(*WIDGET)
    return w


@pytest.fixture
def notes():
    """Notifications shown during the test: list of (severity, message)."""
    from napari.utils.notifications import notification_manager

    got = []

    def record(n):
        got.append((str(n.severity), str(n.message)))

    notification_manager.notification_ready.connect(record)
    yield got
    notification_manager.notification_ready.disconnect(record)


@pytest.fixture
def wait_idle():
    """wait_idle(qtbot, widget): wait until the widget's run has finished and been handled."""

    def wait(qtbot, w, timeout=60000):
        qtbot.waitUntil(lambda: not w.busy, timeout=timeout)
        qtbot.wait(10)  # let the worker's last signals be delivered

    return wait


@pytest.fixture
def phantom():
    from wellcomposed.data import noisy_phantom

    return noisy_phantom(shape=(32, 32, 32), sigma=0.3, seed=0).astype(np.uint8)


@pytest.fixture
def small_labels():
    from wellcomposed.data import load_tissue

    return np.ascontiguousarray(load_tissue()[20:60, 90:130, 70:110])


def on_xcb():
    return os.environ.get("QT_QPA_PLATFORM", "xcb") == "xcb" and bool(os.environ.get("DISPLAY"))


@pytest.fixture
def needs_gl(qapp):
    """Skip under QT_QPA_PLATFORM=offscreen: no OpenGL, napari cannot draw Image layers."""
    from qtpy.QtGui import QGuiApplication

    if QGuiApplication.platformName() == "offscreen":
        pytest.skip("Image layers need OpenGL (run under xvfb-run)")
