"""Helpers shared by the command-line tests (test_cli, test_cli_mesh, test_slicer)."""


def one_error_line(err):
    """The CLI's error output ``err``: exactly one ``wellcomposed: error: ...`` line, no
    traceback; returns that line."""
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("wellcomposed: error: ")
    assert "Traceback" not in err
    return lines[0]
