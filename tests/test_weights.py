"""fmu_controller.weights: the JSON weights files, written and refused."""

import json
from pathlib import Path

import numpy as np
import pytest

from fmu_controller.weights import FORMAT, WeightsError, load_weights, save_weights

SHAPE_W, SHAPE_V = (11, 2), (6, 10)          # N_h = 10, n = 2, p = 1


def _saved(tmp_path, W_saved, V_saved, **edit):
    path = tmp_path / "w.json"
    save_weights(path, W_saved, V_saved)
    doc = json.loads(path.read_text())
    doc.update(edit)
    path.write_text(json.dumps(doc))
    return path


def test_a_saved_file_loads_back_exactly(tmp_path):
    rng = np.random.default_rng(1)
    W, V = rng.standard_normal(SHAPE_W), rng.standard_normal(SHAPE_V)
    path = _saved(tmp_path, W, V)
    W2, V2 = load_weights(path, SHAPE_W, SHAPE_V)
    np.testing.assert_array_equal(W2, W)
    np.testing.assert_array_equal(V2, V)
    doc = json.loads(path.read_text())
    assert doc["format"] == FORMAT and (doc["n"], doc["p"], doc["N_h"]) == (2, 1, 10)


@pytest.mark.parametrize("W, V, edit, message", [
    (np.zeros(SHAPE_W), np.zeros(SHAPE_V), {"format": "nnhfc-weights/2"}, "format is not 'nnhfc-weights/1'"),
    # another number of joints: W of a three-joint controller
    (np.zeros((11, 3)), np.zeros(SHAPE_V), {}, "W has shape (11, 3), this controller needs (11, 2)"),
    # another number of free coordinates: V of p = 2 (5p + 1 = 11 rows)
    (np.zeros(SHAPE_W), np.zeros((11, 10)), {}, "V has shape (11, 10), this controller needs (6, 10)"),
    (np.zeros(SHAPE_W), np.zeros(SHAPE_V), {"V": "abc"}, "V is missing or not numeric"),
    (np.zeros(SHAPE_W), np.zeros(SHAPE_V), {"W": [[1.0, float("nan")]] * 11}, "W has non-finite entries"),
])
def test_a_file_of_another_format_or_size_is_refused_by_name(tmp_path, W, V, edit, message):
    path = _saved(tmp_path, W, V, **edit)
    with pytest.raises(WeightsError) as err:
        load_weights(path, SHAPE_W, SHAPE_V)
    assert str(err.value) == f"weights_file = {str(path)!r}: {message}"


def test_the_saved_document_records_sizes_time_and_parameters(tmp_path):
    """n and N_h from the shapes, p from V's 5p + 1 rows (theory N1), the time, and the
    parameters as plain JSON (bools, ints and strings kept, numbers as floats)."""
    path = tmp_path / "w.json"
    save_weights(path, np.ones((11, 3)), np.ones((11, 7)), time=20.0,
                 parameters={"learning": True, "weight_seed": 3, "mode": "nn", "Kv": np.float32(20.5)})
    doc = json.loads(path.read_text())
    assert (doc["n"], doc["p"], doc["N_h"]) == (3, 2, 7)
    assert all(type(doc[k]) is int for k in ("n", "p", "N_h"))
    assert doc["shape_W"] == [11, 3] and doc["shape_V"] == [11, 7]
    assert doc["time"] == 20.0
    assert doc["parameters"] == {"learning": True, "weight_seed": 3, "mode": "nn", "Kv": 20.5}
    assert type(doc["parameters"]["weight_seed"]) is int
    assert json.loads(path.read_text())["W"] == np.ones((11, 3)).tolist()
    save_weights(path, np.zeros(SHAPE_W, dtype=int), np.zeros(SHAPE_V, dtype=int))
    doc = json.loads(path.read_text())
    assert doc["time"] is None and doc["parameters"] == {}
    # integer arrays are written as the floats a controller's weights are
    assert type(doc["W"][0][0]) is float and type(doc["V"][0][0]) is float


def test_a_failed_save_names_the_path_keeps_the_old_file_and_leaves_no_temporary(tmp_path, monkeypatch):
    import os
    good = tmp_path / "w.json"
    save_weights(good, np.ones(SHAPE_W), np.ones(SHAPE_V))
    before = good.read_bytes()

    renamed = []

    def full_disk(src, dst):
        renamed.append((Path(src), Path(dst)))
        raise OSError(28, "No space left on device")
    monkeypatch.setattr(os, "replace", full_disk)
    with pytest.raises(WeightsError) as err:
        save_weights(good, np.zeros(SHAPE_W), np.zeros(SHAPE_V))
    assert str(err.value) == f"weights_out = {str(good)!r}: cannot be written (No space left on device)"
    # the temporary was beside the target (a rename within one folder is atomic), hidden, *.tmp
    (src, dst), = renamed
    assert dst == good and src.parent == good.parent
    assert src.name.startswith(".w.json.") and src.name.endswith(".tmp")
    monkeypatch.undo()
    assert good.read_bytes() == before                      # the good file is still there
    assert sorted(p.name for p in tmp_path.iterdir()) == ["w.json"]   # and no temporary


@pytest.mark.parametrize("make, what", [
    (lambda p: p.mkdir(), "it is a directory"),
    (lambda p: __import__("os").mkfifo(p), "it is not a regular file"),
])
def test_a_save_onto_something_that_is_no_file_is_refused(tmp_path, make, what):
    target = tmp_path / "w.json"
    make(target)
    with pytest.raises(WeightsError) as err:
        save_weights(target, np.zeros(SHAPE_W), np.zeros(SHAPE_V))
    assert str(err.value) == f"weights_out = {str(target)!r}: cannot be written ({what})"


def test_a_save_into_a_missing_folder_is_refused(tmp_path):
    target = tmp_path / "nope" / "w.json"
    with pytest.raises(WeightsError, match=r"weights_out = .*: cannot be written \(No such file or directory\)"):
        save_weights(target, np.zeros(SHAPE_W), np.zeros(SHAPE_V))


def _load_error(path):
    with pytest.raises(WeightsError) as err:
        load_weights(path, SHAPE_W, SHAPE_V)
    return str(err.value)


def test_what_is_not_a_readable_regular_file_is_refused_at_once(tmp_path):
    """No such file, a directory, a FIFO (a read would block: opened non-blocking and refused
    by its type), a device: each named, in one line."""
    import os
    missing = tmp_path / "none.json"
    assert _load_error(missing) == f"weights_file = {str(missing)!r}: no such file"
    assert _load_error(tmp_path) == f"weights_file = {str(tmp_path)!r}: is a directory, not a regular file"
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    assert _load_error(fifo) == f"weights_file = {str(fifo)!r}: is a FIFO, not a regular file"
    assert _load_error("/dev/null") == "weights_file = '/dev/null': is a device, not a regular file"


def test_the_size_limit_is_exactly_max_bytes(tmp_path):
    """A sparse file of MAX_BYTES is read (and is no JSON); one byte more is refused by its size
    before anything is read."""
    from fmu_controller.weights import MAX_BYTES
    at, over = tmp_path / "at.json", tmp_path / "over.json"
    for path, size in ((at, MAX_BYTES), (over, MAX_BYTES + 1)):
        with open(path, "wb") as fh:
            fh.truncate(size)
    assert _load_error(at).startswith(f"weights_file = {str(at)!r}: not a JSON weights file (")
    assert _load_error(over) == (f"weights_file = {str(over)!r}: is {MAX_BYTES + 1} bytes, more than a "
                                 f"weights file's {MAX_BYTES} at most")


@pytest.mark.parametrize("data, message", [
    (b"{not json", "not a JSON weights file (Expecting property name enclosed in double quotes: "
                   "line 1 column 2 (char 1))"),
    (b"[" * 100000 + b"]" * 100000, "not a JSON weights file (nested too deeply)"),
    (b"\xff\xfe{}", "not a JSON weights file ('utf-8' codec can't decode byte 0xff in position 0: "
                    "invalid start byte)"),
    (b'["nnhfc-weights/1"]', "format is not 'nnhfc-weights/1'"),
    (b'{"format": "nnhfc-weights/1", "V": [[0]]}', "W is missing or not numeric"),
])
def test_malformed_documents_are_refused_by_name(tmp_path, data, message):
    path = tmp_path / "w.json"
    path.write_bytes(data)
    assert _load_error(path) == f"weights_file = {str(path)!r}: {message}"


def test_a_socket_and_an_unopenable_name_are_refused_by_name(tmp_path):
    """A socket cannot even be opened (ENXIO); a name longer than a file name may be neither."""
    import socket
    sock_path = tmp_path / "s.sock"
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as sock:
        sock.bind(str(sock_path))
        assert _load_error(sock_path) == (f"weights_file = {str(sock_path)!r}: cannot be opened "
                                          "(No such device or address)")
    long_name = tmp_path / ("w" * 300)                      # longer than a file name may be
    assert _load_error(long_name) == f"weights_file = {str(long_name)!r}: cannot be opened (File name too long)"


def test_a_valid_file_of_exactly_max_bytes_loads(tmp_path):
    """The whole of a MAX_BYTES file is read: a valid document padded to that size loads."""
    from fmu_controller.weights import MAX_BYTES
    W, V = np.full(SHAPE_W, 0.5), np.full(SHAPE_V, -0.25)
    path = tmp_path / "w.json"
    save_weights(path, W, V)
    text = path.read_bytes()
    path.write_bytes(b" " * (MAX_BYTES - len(text)) + text)
    assert path.stat().st_size == MAX_BYTES
    W2, V2 = load_weights(path, SHAPE_W, SHAPE_V)
    np.testing.assert_array_equal(W2, W)
    np.testing.assert_array_equal(V2, V)


def test_a_file_that_grows_past_the_limit_after_its_size_was_read_is_refused(tmp_path, monkeypatch):
    """The size is checked again on what was read (a file can grow between fstat and read)."""
    import os

    from fmu_controller.weights import MAX_BYTES
    path = tmp_path / "w.json"
    with open(path, "wb") as fh:
        fh.truncate(MAX_BYTES + 10)
    real = os.fstat

    def small(fd):
        st = real(fd)
        return os.stat_result((st.st_mode, st.st_ino, st.st_dev, st.st_nlink, st.st_uid, st.st_gid,
                               100, st.st_atime, st.st_mtime, st.st_ctime))
    monkeypatch.setattr(os, "fstat", small)
    assert _load_error(path) == f"weights_file = {str(path)!r}: has more than {MAX_BYTES} bytes"


def test_a_read_error_is_refused_by_name(tmp_path, monkeypatch):
    import os
    path = _saved(tmp_path, np.zeros(SHAPE_W), np.zeros(SHAPE_V))

    def failing(fd, n):
        raise OSError(5, "Input/output error")
    monkeypatch.setattr(os, "read", failing)
    assert _load_error(path) == f"weights_file = {str(path)!r}: cannot be read (Input/output error)"


def test_a_block_device_is_refused_as_a_device():
    import glob
    import os
    import stat as st
    blocks = [p for p in sorted(glob.glob("/dev/*")) if st.S_ISBLK(os.stat(p).st_mode) and os.access(p, os.R_OK)]
    if not blocks:
        pytest.skip("no readable block device on this machine")
    assert _load_error(blocks[0]) == f"weights_file = {blocks[0]!r}: is a device, not a regular file"
