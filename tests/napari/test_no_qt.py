"""Importing wellcomposed (and the plugin's reader module) never imports Qt or napari."""

import subprocess
import sys

GUI = ("qtpy", "PyQt5", "PyQt6", "PySide2", "PySide6", "napari", "magicgui", "vispy")


def _loaded_after(code):
    out = subprocess.run(
        [sys.executable, "-c", code + "\nimport sys\nprint(' '.join(sorted(m for m in sys.modules "
         f"if m.split('.')[0] in {GUI!r})))"],
        capture_output=True, text=True, check=True)
    return out.stdout.split()


def test_import_wellcomposed_does_not_import_qt():
    assert _loaded_after("import wellcomposed, wellcomposed.io, wellcomposed.data") == []


def test_reader_module_does_not_import_qt():
    assert _loaded_after("import wellcomposed.napari._io, wellcomposed.napari._sites") == []


def test_model_and_jobs_do_not_import_qt():
    """The session model, the label tables and the big-layer jobs are Qt- and napari-free."""
    assert _loaded_after("import wellcomposed.napari._model, wellcomposed.labeltable, "
                         "wellcomposed.napari._lazy, wellcomposed.napari._jobs, "
                         "wellcomposed.napari._warmup, wellcomposed.napari._state, "
                         "wellcomposed.napari._text") == []
