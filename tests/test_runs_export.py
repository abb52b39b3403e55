"""``softpneu runs export ID... --format csv|npz|parquet --out DIR``: files that stand on their own."""

from __future__ import annotations

import json
import sys

import numpy as np
import pytest
from test_runs_cli import CH, _rows, runs

from softpneu.server.exports import read_npz
from softpneu.server.store import Store


@pytest.fixture
def two(tmp_path):
    path = str(tmp_path / "experiments.db")
    store = Store(path)
    store.start()
    ids = []
    for k in range(2):
        rid = store.create_run(rig="sim", plant="planar", controller="idapbc", channels=list(CH), rate=1000.0,
                               duration=0.3, realtime=False, gains={"kp": 0.5 + k})
        rows = _rows(300, 0.5 + 0.1 * k)
        rows[7, 2], rows[8, 2], rows[9, 4] = np.nan, np.inf, -np.inf
        store.add_samples(rid, CH, rows)
        store.add_event(rid, 0.0, "start", {"setpoint": {"theta": 0.5}})
        store.finish_run(rid, "completed", metrics={"theta_iae": 0.1 + k}, ticks=300)
        ids.append(rid)
    store.stop()
    return path, ids


def _bits(a):
    return np.asarray(a, dtype=np.float64).view(np.uint64)


def test_npz_and_parquet_of_several_runs_equal_the_store_bit_for_bit(two, tmp_path, capsys):
    import pyarrow.parquet as pq

    path, ids = two
    out = tmp_path / "files"
    store = Store.open_direct(path)
    for fmt in ("npz", "parquet"):
        code, _, err = runs(capsys, "export", *map(str, ids), "--db", path, "--format", fmt, "--out", str(out))
        assert code == 0 and err.count(f".{fmt}") == 2, err
        for rid in ids:
            want = store.run(rid)
            data = (out / f"run-{rid}.{fmt}").read_bytes()
            if fmt == "npz":
                arrays, row, events = read_npz(data)
            else:
                table = pq.read_table(out / f"run-{rid}.parquet")
                arrays = {c: table.column(c).to_numpy() for c in table.column_names}
                row = json.loads(table.schema.metadata[b"softpneu.run"])
                events = json.loads(table.schema.metadata[b"softpneu.events"])
            assert list(arrays) == list(CH) and row == want.row and events == want.events
            for c, values in want.arrays().items():
                np.testing.assert_array_equal(_bits(arrays[c]), _bits(values), err_msg=c)  # NaN, +-inf kept


def test_csv_to_a_folder_has_its_metadata_beside_it_and_the_old_form_still_works(two, tmp_path, capsys):
    path, ids = two
    code, _, _ = runs(capsys, "export", str(ids[0]), "--db", path, "--out", str(tmp_path), "--channels", "theta")
    assert code == 0
    text = (tmp_path / f"run-{ids[0]}.csv").read_text().splitlines()
    assert text[0] == "t,theta" and len(text) == 301
    meta = json.loads((tmp_path / f"run-{ids[0]}.meta.json").read_text())
    assert meta["run"]["id"] == ids[0] and meta["events"][0]["kind"] == "start"
    code, out, _ = runs(capsys, "export", str(ids[1]), "--db", path, "--every", "100")  # one run to stdout
    assert code == 0 and out.splitlines()[0].startswith("t,theta") and len(out.splitlines()) == 4


def test_bad_exports_exit_2_naming_the_flag(two, tmp_path, capsys, monkeypatch):
    path, ids = two
    code, _, err = runs(capsys, "export", str(ids[0]), "--db", path, "--format", "npz")
    assert code == 2 and "--out: give the folder" in err
    code, _, err = runs(capsys, "export", str(ids[0]), "--db", path, "--format", "xlsx", "--out", str(tmp_path))
    assert code == 2 and "--format: must be one of csv, json, npz, parquet" in err
    code, _, err = runs(capsys, "export", str(ids[0]), "99", "--db", path, "--out", str(tmp_path))
    assert code == 2 and "no run 99" in err
    monkeypatch.setitem(sys.modules, "pyarrow", None)  # an installation without the parquet extra
    code, _, err = runs(capsys, "export", str(ids[0]), "--db", path, "--format", "parquet", "--out", str(tmp_path))
    assert code == 2 and "pip install 'softpneu[parquet]'" in err and "--format" in err
    assert not list(tmp_path.glob("*.parquet"))
