"""fmu_controller.weights: the JSON weights files, written and refused."""

import json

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
