"""Importing pairs from wide CSV files and Touchstone folders, and refusing malformed input clearly."""

from pathlib import Path

import numpy as np
import pytest

from tunekit.data.dataset import Dataset, DatasetError, read_dataset
from tunekit.data.importers import import_csv, import_touchstone, touchstone_parameters, write_csv

SHARED = Path(__file__).resolve().parents[2] / ".." / "shared" / "data" / "filter12-cst"


def small_dataset(num_pairs=5, num_points=4, s21=True, seed=0) -> Dataset:
    rng = np.random.default_rng(seed)
    cplx = lambda: 0.5 * (rng.random((num_pairs, num_points)) + 1j * rng.random((num_pairs, num_points)))  # noqa: E731
    return Dataset(np.linspace(730.0, 748.0, num_points), rng.uniform(-3, 3, (num_pairs, 2)), cplx(),
                   cplx() if s21 else None, ["R1", "R2"], [-3.0, -3.0], [3.0, 3.0])


# -- CSV ----------------------------------------------------------------------------------------


@pytest.mark.parametrize("parts", ["re/im", "dB/deg"])
def test_csv_round_trip(tmp_path, parts):
    data = small_dataset()
    write_csv(data, tmp_path / "pairs.csv", parts=parts)
    back = import_csv(tmp_path / "pairs.csv", tmp_path / "pairs.h5", screw_low=-3, screw_high=3,
                      passband_mhz=[731, 747], return_loss_db=20)
    again = read_dataset(tmp_path / "pairs.h5")
    for got in (back, again):
        assert got.screw_names == ["R1", "R2"]
        np.testing.assert_array_equal(got.screws, data.screws)
        np.testing.assert_array_equal(got.frequencies_mhz, data.frequencies_mhz)
        exact = parts == "re/im"
        np.testing.assert_allclose(got.s11, data.s11, rtol=0 if exact else 1e-12, atol=0 if exact else 1e-14)
        np.testing.assert_allclose(got.s21, data.s21, rtol=0 if exact else 1e-12, atol=0 if exact else 1e-14)
        assert got.spec.passband_mhz == (731.0, 747.0) and got.source == "csv" and got.extra["phase_known"]


def test_csv_in_db_only_has_unknown_phase_and_takes_ghz_headers(tmp_path):
    (tmp_path / "db.csv").write_text("# measured on bench 2\nz1,z2,S11_dB@0.731GHz,S11_dB@0.739GHz\n"
                                     "0,1,-20,-3\n1,0,-6,-40\n")
    data = import_csv(tmp_path / "db.csv")
    np.testing.assert_allclose(data.frequencies_mhz, [731.0, 739.0])
    np.testing.assert_allclose(np.abs(data.s11[0]), [0.1, 10 ** (-3 / 20)])
    assert data.s21 is None and not data.extra["phase_known"]
    np.testing.assert_array_equal(data.screw_low, [0, 0])  # the data's range by default


def test_csv_screws_option_picks_columns_and_normalise_maps_onto_the_screw_range(tmp_path):
    (tmp_path / "p.csv").write_text("id,a,b,S11_re@1,S11_re@2,S11_im@1,S11_im@2\n"
                                    "7,10,0,0.1,0.1,0,0\n8,20,5,0.2,0.2,0,0\n9,15,10,0.3,0.3,0,0\n")
    data = import_csv(tmp_path / "p.csv", screws=["a", "b"], normalise=True, screw_unit="mm")
    np.testing.assert_allclose(data.screws, [[-3, -3], [3, 0], [0, 3]])
    assert data.screw_unit == "normalised" and data.extra["original_screw_low"] == [10, 0]
    assert data.extra["original_screw_unit"] == "mm"


BAD_CSV = {
    "missing column": ("a,b,S11_re@1,S11_re@2,S11_im@1\n0,0,1,1,1\n", r"missing column S11_im@2"),
    "missing partner": ("a,S11_re@1,S11_re@2\n0,1,1\n", r"no S11_im partners; missing column S11_im@1"),
    "ragged row": ("a,S11_re@1,S11_im@1\n0,1,1\n1,1\n", r"line 3: 2 fields, but the header has 3"),
    "non-numeric": ("a,S11_re@1,S11_im@1\n0,1,1\n1,x1,1\n", r"line 3, column 'S11_re@1': 'x1' is not a number"),
    "NaN": ("a,S11_re@1,S11_im@1\n0,nan,1\n", r"line 2, column 'S11_re@1': 'nan' is not a finite number"),
    "empty cell": ("a,S11_re@1,S11_im@1\n0,,1\n", r"line 2, column 'S11_re@1': '' is not a number"),
    "mismatched grids": ("a,S11_re@1,S11_im@1,S21_re@1.5,S21_im@1.5\n0,1,1,1,1\n", r"S21_re columns are on a different frequency grid"),
    "duplicate states": ("a,b,S11_re@1,S11_im@1\n0,1,0.5,0.5\n2,1,0.5,0.5\n0,1,0.3,0.5\n", r"line 2 and line 4 have the same screw positions"),
    "screw after S": ("a,S11_re@1,S11_im@1,b\n0,1,1,1\n", r"column 4 'b' comes after the S-parameter columns"),
    "no S11": ("a,b\n0,1\n", r"no S11 columns found"),
    "bad S name": ("a,S11_real@1\n0,1\n", r"does not follow"),
    "empty": ("", r"is empty"),
    "header only": ("a,S11_re@1,S11_im@1\n", r"no rows of data"),
}


@pytest.mark.parametrize("case", BAD_CSV)
def test_bad_csv_is_a_clear_error_and_writes_nothing(tmp_path, case):
    text, message = BAD_CSV[case]
    (tmp_path / "bad.csv").write_text(text)
    with pytest.raises(DatasetError, match=message) as error:
        import_csv(tmp_path / "bad.csv", tmp_path / "out.h5")
    assert "bad.csv" in str(error.value)
    assert not (tmp_path / "out.h5").exists()


def test_csv_with_a_screw_named_that_is_not_there(tmp_path):
    (tmp_path / "p.csv").write_text("a,S11_re@1,S11_im@1\n0,1,1\n1,1,1\n")
    with pytest.raises(DatasetError, match=r"screw column\(s\) \['b'\] are missing; the leading columns are \['a'\]"):
        import_csv(tmp_path / "p.csv", screws=["a", "b"])


# -- Touchstone ----------------------------------------------------------------------------------


def write_s2p(path: Path, frequencies_mhz, s11, s21, parameters: dict | None = None) -> Path:
    """A Touchstone v1 two-port file as CST writes it, with the geometry in a Parameters comment."""
    lines = ["! TOUCHSTONE file written by a test"]
    if parameters is not None:
        lines.append("! Parameters = {" + "; ".join(f"{k}={float(v)!r}" for k, v in parameters.items()) + "}")
    lines.append("# MHz S RI R 50")
    for f, a, b in zip(np.asarray(frequencies_mhz).tolist(), np.asarray(s11).tolist(), np.asarray(s21).tolist()):
        lines.append(f"{f!r} {a.real!r} {a.imag!r} {b.real!r} {b.imag!r} {b.real!r} {b.imag!r} {a.real!r} {a.imag!r}")
    path.write_text("\n".join(lines) + "\n")
    return path


@pytest.fixture
def touchstone_folder(tmp_path):
    data = small_dataset(num_pairs=4, num_points=6)
    folder = tmp_path / "sweeps"
    folder.mkdir()
    for i in range(data.num_pairs):
        write_s2p(folder / f"{i:03d}_Sprms.s2p", data.frequencies_mhz, data.s11[i], data.s21[i],
                  {"width": 4.0, "R1": data.screws[i, 0], "R2": data.screws[i, 1], "order": 2})
    return folder, data


def test_touchstone_positions_from_the_comments(touchstone_folder, tmp_path):
    folder, data = touchstone_folder
    imported = import_touchstone(folder, tmp_path / "t.h5")
    assert imported.screw_names == ["R1", "R2"]  # the parameters that differ between the files
    np.testing.assert_array_equal(imported.screws, data.screws)
    np.testing.assert_allclose(imported.frequencies_mhz, data.frequencies_mhz, rtol=1e-12)
    np.testing.assert_allclose(imported.s11, data.s11, rtol=1e-12)
    np.testing.assert_allclose(imported.s21, data.s21, rtol=1e-12)
    assert read_dataset(tmp_path / "t.h5").extra["files"][0] == "000_Sprms.s2p"


def test_touchstone_positions_from_a_side_table(touchstone_folder, tmp_path):
    folder, data = touchstone_folder
    rows = "\n".join(f"{i:03d}_Sprms.s2p,{float(data.screws[i, 1])!r},{float(data.screws[i, 0])!r}" for i in range(4))
    (tmp_path / "table.csv").write_text("file,R2,R1\n" + rows + "\n")
    imported = import_touchstone(folder, table=tmp_path / "table.csv", screws=["R1", "R2"])
    np.testing.assert_array_equal(imported.screws, data.screws)


def test_touchstone_with_the_wrong_port_count(touchstone_folder, tmp_path):
    import skrf

    folder, _ = touchstone_folder
    network = skrf.Network(frequency=skrf.Frequency(730, 748, 6, unit="mhz"), s=np.zeros((6, 3, 3)), name="three")
    network.write_touchstone(str(folder / "three"))
    with pytest.raises(DatasetError, match=r"three.s3p' has 3 ports; tunekit data sets hold 1-port"):
        import_touchstone(folder, tmp_path / "t.h5")
    assert not (tmp_path / "t.h5").exists()


def test_touchstone_mixed_port_counts_and_grids(touchstone_folder, tmp_path):
    folder, data = touchstone_folder
    write_s2p(folder / "999_other_grid.s2p", data.frequencies_mhz + 1, data.s11[0], data.s21[0],
              {"width": 4.0, "R1": 9.0, "R2": 9.0, "order": 2})
    with pytest.raises(DatasetError, match=r"999_other_grid.s2p' is on a different frequency grid"):
        import_touchstone(folder)
    (folder / "999_other_grid.s2p").unlink()
    lines = ["! Parameters = {width=4; R1=7; R2=7; order=2}", "# MHz S RI R 50"]
    lines += [f"{f!r} 0.1 0.2" for f in data.frequencies_mhz.tolist()]
    (folder / "998_one_port.s1p").write_text("\n".join(lines) + "\n")
    with pytest.raises(DatasetError, match=r"has 2 port\(s\) but '000_Sprms.s2p' has 1|has 1 port\(s\) but"):
        import_touchstone(folder)


def test_touchstone_missing_positions(touchstone_folder, tmp_path):
    folder, data = touchstone_folder
    with pytest.raises(DatasetError, match=r"parameter\(s\) \['depth'\] are missing from its Parameters comment"):
        import_touchstone(folder, screws=["R1", "depth"])
    (tmp_path / "table.csv").write_text("file,R1,R2\n000_Sprms.s2p,1,2\n")
    with pytest.raises(DatasetError, match=r"no row for 3 Touchstone file\(s\), e.g. '001_Sprms.s2p'"):
        import_touchstone(folder, table=tmp_path / "table.csv")
    write_s2p(folder / "004_bare.s2p", data.frequencies_mhz, data.s11[0], data.s21[0])
    with pytest.raises(DatasetError, match=r"004_bare.s2p' has no '! Parameters"):
        import_touchstone(folder)


def test_touchstone_duplicate_states(touchstone_folder):
    folder, data = touchstone_folder
    write_s2p(folder / "004_repeat.s2p", data.frequencies_mhz, data.s11[1], data.s21[1],
              {"width": 4.0, "R1": data.screws[0, 0], "R2": data.screws[0, 1], "order": 2})
    with pytest.raises(DatasetError, match=r"file '000_Sprms.s2p' and file '004_repeat.s2p' have the same screw positions"):
        import_touchstone(folder)


@pytest.mark.skipif(not SHARED.is_dir(), reason="the shared filter12-cst data are not checked out beside the repo")
def test_real_cst_sweeps_import(tmp_path):
    data = import_touchstone(SHARED, tmp_path / "f12.h5", limit=4, screw_unit="mm")
    assert data.num_pairs == 4 and data.num_points == 1001 and data.s21 is not None
    assert touchstone_parameters(SHARED / "000_Sprms.s2p")["order"] == 12
    assert "cavity_l1" in data.screw_names and "order" not in data.screw_names
    np.testing.assert_allclose(data.frequencies_mhz[[0, -1]], [12660.0, 12800.0])
    assert 15.0 < data.screws[0, data.screw_names.index("cavity_l1")] < 15.5  # mm, as in the comment
    assert np.all(np.abs(data.s11) <= 1 + 1e-6)
