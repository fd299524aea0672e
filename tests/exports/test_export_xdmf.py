"""RUN.xdmf: written by ``run`` beside the archive and by ``export xdmf``; read back by VTK's
XDMF reader (the one ParaView and VisIt use), every snapshot equal to the archive's."""

import shutil
from pathlib import Path

import numpy as np
import pytest
from vtkmodules.util.numpy_support import vtk_to_numpy
from vtkmodules.vtkCommonExecutionModel import vtkStreamingDemandDrivenPipeline
from vtkmodules.vtkIOXdmf2 import vtkXdmfReader

from rubblebridge.archive import Archive
from rubblebridge.cli import main
from rubblebridge.run import Run

TINY = Path(__file__).resolve().parents[1] / "data" / "tiny.toml"


@pytest.fixture(scope="module")
def analysed(tmp_path_factory):
    out = tmp_path_factory.mktemp("xdmf") / "tiny.h5md"
    Run.from_toml(TINY, output=out, progress=False, overrides={"solver.n_snapshots": 4}).execute()
    return out


def read_all(path: Path):
    """(times, [(points, {field: array})]) through vtkXdmfReader, one entry per time step."""
    r = vtkXdmfReader()
    r.SetFileName(str(path))
    r.UpdateInformation()
    times = r.GetOutputInformation(0).Get(vtkStreamingDemandDrivenPipeline.TIME_STEPS())
    frames = []
    for t in times:
        r.UpdateTimeStep(t)
        o = r.GetOutputDataObject(0)
        pd = o.GetPointData()
        fields = {pd.GetArrayName(i): vtk_to_numpy(pd.GetArray(i)).copy() for i in range(pd.GetNumberOfArrays())}
        frames.append((vtk_to_numpy(o.GetPoints().GetData()).copy(), fields, o.GetNumberOfCells()))
    return np.asarray(times), frames


def check_equal(xdmf: Path, archive: Path):
    a = Archive(archive)
    snaps = list(a.snapshots())
    times, frames = read_all(xdmf)
    assert len(frames) == len(snaps) == a.n_snapshots() >= 3
    setup = a.read_stage("impact")
    fid = a.read_stage("analysis").particles["fragment_id"]
    for t, (pts, fields, ncells), s in zip(times, frames, snaps):
        assert t == s.time
        assert ncells == setup.body.n == pts.shape[0]   # one vertex per particle, target and projectile
        np.testing.assert_allclose(pts, s.position, rtol=1e-15, atol=0)   # nm in the archive, m here
        np.testing.assert_array_equal(fields["velocity"], s.velocity)
        for name in ("damage", "pressure", "density", "energy"):
            np.testing.assert_array_equal(fields[name], getattr(s, name), err_msg=name)
        for name in ("mass", "pebble_id", "material_id", "body_id", "h"):
            np.testing.assert_array_equal(fields[name], getattr(setup.body, name), err_msg=name)
        np.testing.assert_array_equal(fields["fragment_id"], fid)
    return times


def test_run_writes_xdmf_that_vtk_reads_equal_to_the_archive(analysed):
    xdmf = analysed.with_suffix(".xdmf")
    assert xdmf.is_file() and xdmf.stat().st_size < 200_000   # references, no particle data
    times = check_equal(xdmf, analysed)
    assert times[-1] > times[0]


def test_export_xdmf_for_an_old_archive_and_a_moved_pair(analysed, tmp_path, capsys):
    moved = tmp_path / "elsewhere" / "old.h5md"
    moved.parent.mkdir()
    shutil.copy(analysed, moved)
    assert main(["export", "xdmf", str(moved)]) == 0
    assert capsys.readouterr().out.strip() == str(moved.with_suffix(".xdmf"))
    check_equal(moved.with_suffix(".xdmf"), moved)
    # an XDMF written elsewhere points back with a relative path
    other = tmp_path / "views" / "v.xdmf"
    assert main(["export", "xdmf", str(moved), str(other)]) == 0
    check_equal(other, moved)


def test_export_xdmf_bad_input_is_exit_2(tmp_path, capsys):
    assert main(["export", "xdmf", str(tmp_path / "none.h5md")]) == 2
    assert "no such run archive" in capsys.readouterr().err
    (tmp_path / "t.h5md").write_text("not hdf5")
    assert main(["export", "xdmf", str(tmp_path / "t.h5md")]) == 2
    assert "not an HDF5 file" in capsys.readouterr().err
