"""Screenshots of the napari plugin for docs/napari.md, on the 200-label atlas-like sample.

Run under an X server with OpenGL (``QT_QPA_PLATFORM=offscreen`` renders a black canvas), in a
1280×1024 window as a clinician's screen would have:

    xvfb-run -a -s "-screen 0 1280x1024x24" .venv/bin/python tools/napari_screenshots.py

Writes docs/img/napari-window.png (the whole window after Find, axial plane, on a
configuration), napari-defects.png (its canvas), napari-preview.png (the whole window with the
preview in yellow), napari-importance.png (the dock widget: label table after a preview) and
napari-stale.png (the dock widget after a label was moved: the preview is out of date) and
napari-surface.png (after Accept: the left white matter's exported surface, 3D view).
"""

import os
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
os.environ.setdefault("NUMBA_CACHE_DIR", str(ROOT / ".numba_cache"))

import napari  # noqa: E402
from qtpy.QtWidgets import QApplication  # noqa: E402

OUT = ROOT / "docs" / "img"
SIZE = (1280, 1024)


def settle(seconds=0.3):
    end = time.perf_counter() + seconds
    while time.perf_counter() < end:
        QApplication.processEvents()
        time.sleep(0.01)


def wait(widget):
    while widget.busy or not widget.ready:
        settle(0.05)
    settle(0.4)


def _write(img, path):
    from imageio.v3 import imwrite  # napari depends on imageio

    img = np.asarray(img)
    imwrite(path, img)
    print("wrote", path, img.shape, "mean", float(img[..., :3].mean()))


def save_window(viewer, path):
    _write(viewer.screenshot(canvas_only=False, flash=False), path)


def save_canvas(viewer, path):
    _write(viewer.screenshot(canvas_only=True, flash=False), path)


def save_widget(widget, path):
    pix = widget.grab()
    pix.save(str(path))
    print("wrote", path, pix.width(), pix.height())


def zoom_mm(viewer, widget, mm):
    """Zoom so that about ``mm`` millimetres fit across the canvas."""
    canvas = widget._camera()
    w = viewer.window._qt_viewer.canvas.native.width()
    canvas.zoom = w / mm


def main():
    OUT.mkdir(parents=True, exist_ok=True)
    viewer = napari.Viewer(show=True, title="wellcomposed")
    viewer.window._qt_window.resize(*SIZE)
    [layer] = viewer.open_sample("wellcomposed", "parcellation")
    _, widget = viewer.window.add_plugin_dock_widget("wellcomposed", "Well-composed repair")
    widget.layer_combo.value = layer
    settle(0.5)
    wait(widget)
    widget.orient("axial")
    settle(0.5)

    # 1. Find, then step to a configuration in a slice with many of them
    widget.find()
    wait(widget)
    pts = widget._points_layer
    zs = np.rint(pts.data[:, 2]).astype(int)
    target = int(np.bincount(zs).argmax())
    # in the axial slice with the most configurations, the one nearest their middle (the
    # view centred on it shows brain all around, not the black outside)
    here = np.flatnonzero(zs == target)
    middle = np.median(pts.data[here, :2], axis=0)
    i = int(here[np.argmin(np.linalg.norm(pts.data[here, :2] - middle, axis=1))])
    widget._site_index = i - 1
    widget.step(+1)
    zoom_mm(viewer, widget, 70)
    settle(1.0)
    save_window(viewer, OUT / "napari-window.png")
    save_canvas(viewer, OUT / "napari-defects.png")

    # 2. Preview: changed voxels in yellow over the label colours
    widget.preview()
    wait(widget)
    pts.visible = False
    if widget._current_layer is not None:
        widget._current_layer.visible = False
    viewer.reset_view()
    widget._camera().zoom *= 1.6
    settle(1.0)
    save_window(viewer, OUT / "napari-preview.png")

    # 3. the label table after the preview (gained / lost), sorted by C1 for viewing (largest
    # first, as one click on the C1 header does; the note says the order is unchanged)
    from qtpy.QtCore import Qt

    from wellcomposed.napari._label_table import C1, RANK

    widget.table.view.sortByColumn(C1, Qt.SortOrder.DescendingOrder)
    settle(0.3)
    save_widget(widget, OUT / "napari-importance.png")
    widget.table.view.sortByColumn(RANK, Qt.SortOrder.AscendingOrder)
    settle(0.3)

    # 4. a label moved after the preview: out of date, Accept disabled
    second = widget.order()[5]
    widget.table.select_value(second)
    widget.table.move_selected("top")
    settle(0.5)
    save_widget(widget, OUT / "napari-stale.png")

    # 5. preview again, Accept, export the surface of the left white matter (shown in 3D)
    widget.preview()
    wait(widget)
    widget.accept()
    settle(0.3)
    label = 2  # Left-Cerebral-White-Matter: a large, folded label
    widget.table.select_value(label)
    viewer.dims.ndisplay = 3  # (a Surface layer sliced in 2D crashed Xvfb's software GL here)
    layer.visible = False
    widget.export_surface(False)  # no file: only the Surface layer
    while widget._surface_job is not None:
        settle(0.05)
    viewer.reset_view()
    verts = widget._surface_layer.data[0]
    viewer.camera.center = tuple((verts.min(0) + verts.max(0)) / 2)
    viewer.camera.angles = (0, -60, 60)
    viewer.camera.zoom *= 1.2
    settle(0.5)
    settle(1.0)
    save_window(viewer, OUT / "napari-surface.png")
    widget.close_session()
    viewer.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
