"""Run-file validation: every bad input is an InputError naming key, value and range;
the CLI exits 2 with one line and no traceback. Property-based: nothing crashes."""

import copy
import re
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from rubblebridge import runfile
from rubblebridge.errors import InputError

INPUTS = Path(__file__).resolve().parents[2] / "inputs"
QUICK = INPUTS / "quickstart.toml"
BASE = tomllib.loads(QUICK.read_text())


def parse(data):
    return runfile.parse(data, base_dir=INPUTS)


@pytest.mark.parametrize("path", sorted(INPUTS.glob("*.toml")), ids=lambda p: p.name)
def test_shipped_run_files_validate(path):
    cfg = runfile.load(path)
    assert cfg.seed >= 0 and cfg.backends["fill"] == "lattice"


def _with(**changes):
    d = copy.deepcopy(BASE)
    for dotted, v in changes.items():
        sec, _, key = dotted.partition("__")
        if key:
            if v is ...:
                d[sec].pop(key, None)
            else:
                d.setdefault(sec, {})[key] = v
        else:
            d[sec] = v
    return d


@pytest.mark.parametrize("changes, match", [
    ({"bogus": {"a": 1}}, r"\[bogus\]: unknown section; valid sections are: pebbles"),
    ({"seedd": 3}, r"seedd: unknown top-level key"),
    ({"seed": -1}, r"seed = -1: must be an integer >= 0"),
    ({"seed": "x"}, r"seed = 'x': must be an integer >= 0"),
    ({"pebbles__alphaa": 2.0}, r"pebbles\.alphaa: unknown key; valid keys are: alpha, density, eta, n"),
    ({"pebbles__alpha": "2.5"}, r"pebbles\.alpha = '2.5': must be a number"),
    ({"pebbles__alpha": -1.0}, r"pebbles\.alpha = -1.0: must be > 0"),
    ({"pebbles__n": 0}, r"pebbles\.n = 0: must be >= 1"),
    ({"pebbles__r_max": 1.0}, r"pebbles.*r_max"),
    ({"pebbles__n": ...}, r"pebbles.*\bn\b"),
    ({"fill__bulk_porosity": 1.5}, r"fill\.bulk_porosity = 1.5: must be"),
    ({"fill__profile": "hollow"}, r"fill\.profile = 'hollow': must be one of"),
    ({"fill__dx": 0.0}, r"fill\.dx = 0.0: must be > 0"),
    ({"fill__backend": "voronoi"}, r"fill\.backend = 'voronoi': unknown filler backend; available: lattice"),
    ({"solver__backend": "gadget"}, r"solver\.backend = 'gadget': unknown solver backend; available: .*lammps-smd"),
    ({"gravity__backend": "fmm"}, r"gravity\.backend = 'fmm': unknown gravity backend; available: .*kdtree"),
    ({"gravity__theta": -0.1}, r"gravity\.theta = -0.1: must be > 0"),
    ({"solver__t_end": -1.0}, r"solver\.t_end = -1.0: must be > 0"),
    ({"impact__speed": 0.0}, r"impact\.speed = 0.0: must be > 0"),
    ({"impact__angle_deg": 95.0}, r"impact\.angle_deg = 95.0: must be >= 0.0 and < 90.0"),
    ({"shape__kind": "cube"}, r"shape\.kind = 'cube': must be one of"),
    ({"material__rho0": -3.0}, r"material\.rho0 = -3.0: must be > 0"),
    ({"material__name": "basalt9"}, r"material\.name = 'basalt9': unknown material; shipped: olivine"),
    ({"material__colour": "red"}, r"material\.colour: unknown key"),
    ({"pebbles": 3}, r"pebbles = 3: must be a table"),
    ({"output__figures": "yes"}, r"output\.figures = 'yes': must be true or false"),
])
def test_bad_values_are_named(changes, match):
    with pytest.raises(InputError, match=match):
        parse(_with(**changes))


def test_gravity_none_takes_no_options():
    cfg = parse(_with(gravity={"backend": "none"}))
    assert cfg.backends["gravity"] is None
    with pytest.raises(InputError, match='gravity.theta: no options allowed with backend = "none"'):
        parse(_with(gravity={"backend": "none", "theta": 0.5}))


def test_stage_hash_tracks_inputs():
    a = parse(BASE)
    b = parse(_with(fill__bulk_porosity=0.35))
    assert a.stage_hash("aggregate") == b.stage_hash("aggregate")
    assert a.stage_hash("excise") == b.stage_hash("excise")
    assert a.stage_hash("fill") != b.stage_hash("fill")
    c = parse(_with(fill__dx=2.0))
    assert a.stage_hash("excise") != c.stage_hash("excise")  # contact gap = h
    d = parse(_with(seed=1))
    assert a.stage_hash("pebbles") != d.stage_hash("pebbles")


def test_overrides():
    cfg = runfile.load(QUICK, overrides={"impact.speed": 3000.0, "solver.backend": "reference"})
    assert cfg.options["impact"].speed == 3000.0 and cfg.backends["solver"] == "reference"


# --------------------------------------------------------------------------- property based

SECTIONS = ["pebbles", "aggregate", "shape", "excise", "fill", "impact", "solver", "gravity", "analysis",
            "material", "output", "bogus"]
values = st.one_of(st.none(), st.booleans(), st.integers(-10**6, 10**6),
                   st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=8),
                   st.lists(st.floats(-1e3, 1e3), max_size=4), st.dictionaries(st.text(max_size=4), st.integers(),
                                                                                max_size=2))


def _keys_of(section):
    return list(BASE.get(section, {}).keys()) + ["backend", "zzz"]


@st.composite
def mutated(draw):
    d = copy.deepcopy(BASE)
    for _ in range(draw(st.integers(1, 4))):
        sec = draw(st.sampled_from(SECTIONS))
        key = draw(st.sampled_from(_keys_of(sec)))
        v = draw(values)
        if v is None:
            d.get(sec, {}).pop(key, None)
        else:
            d.setdefault(sec, {})[key] = v
    return d


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(mutated())
def test_no_input_crashes(data):
    try:
        parse(data)
    except InputError as e:
        msg = str(e)
        assert msg and "\n" not in msg.strip() and "Traceback" not in msg


def _cli(*args):
    return subprocess.run([sys.executable, "-m", "rubblebridge", *args], capture_output=True, text=True)


@pytest.mark.parametrize("content, match", [
    (None, "run file not found"),
    ("seed = [1,\n", "broken TOML"),
    ("[nosuch]\nx = 1\n", "unknown section"),
    ("[pebbles]\nn = 10\nalpha = 2.0\nr_min = 1.0\nr_max = 2.0\ncolour = 1\n", "pebbles.colour: unknown key"),
    ("[pebbles]\nn = 'ten'\nalpha = 2.0\nr_min = 1.0\nr_max = 2.0\n", "pebbles.n = 'ten': must be an integer"),
    ("[fill]\ndx = 1.0\nbulk_porosity = 2.0\n", "fill.bulk_porosity = 2.0: must be"),
    ("[solver]\nbackend = 'gadget'\n", "unknown solver backend; available:"),
])
def test_cli_validate_exits_2_with_one_line(tmp_path, content, match):
    path = tmp_path / "r.toml"
    if content is not None:
        text = QUICK.read_text()
        # append/replace the offending table into an otherwise valid file
        path.write_text(_replace_table(text, content))
    res = _cli("validate", str(path))
    assert res.returncode == 2, res.stdout + res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in res.stderr, res.stderr
    assert match in lines[0]


def _replace_table(text, snippet):
    if snippet.startswith("["):
        name = snippet[1:snippet.index("]")]
        text = re.sub(rf"^\[{re.escape(name)}\][^\[]*", "", text, flags=re.M)
        return text + "\n" + snippet
    return snippet + "\n" + text


def test_cli_validate_ok():
    res = _cli("validate", str(QUICK))
    assert res.returncode == 0 and "valid" in res.stdout


def test_cli_usage_error_exits_2():
    res = _cli("run")
    assert res.returncode == 2 and "Traceback" not in res.stderr
    res = _cli("run", str(QUICK), "--until", "nonsense")
    assert res.returncode == 2 and "invalid choice" in res.stderr


# --------------------------------------------------------------------------- hostile values (issue 16)


@pytest.mark.parametrize("changes, match", [
    ({"impact__speed": 10**400}, r"^impact\.speed = <integer of ~401 digits>: must be a 64-bit integer"),
    ({"pebbles__n": 2**63}, r"^pebbles\.n = 9223372036854775808: must be a 64-bit integer"),
    ({"pebbles__n": 2**40}, r"^pebbles\.n = 1099511627776: gives ~1\.1e\+12 pebbles, more than 2\*\*31 - 1"),
    ({"impact__speed": 299792458.0}, r"^impact\.speed = 299792458\.0: must be > 0\.0 and below the speed of light"),
    ({"pebbles__v_min": 3e8}, r"^pebbles\.v_min = 300000000\.0: .*speed of light"),
    ({"shape__radius": 1e308}, r"^shape\.radius = 1e\+308: must be > 0\.0 and between 1e-6 m and 1e8 m"),
    ({"fill__dx": 1e-3}, r"^fill\.dx = 0\.001 m with shape\.radius = 20 m: gives ~2\.3\de\+13 particles"),
    ({"impact__radius": 1.0}, r"^impact\.radius = 1 m: must be >= the lattice spacing fill\.dx = 1\.5 m"),
    ({"material__name": ["olivine"]}, r"^material\.name = \['olivine'\]: must be a string"),
    ({"material__C1": 10**400}, r"^material\.C1 = <integer of ~401 digits>: must be a 64-bit integer"),
    ({"material__rho0": 1e-280}, r"^material: sound speed .* must be below the speed of light"),
    ({"material__shear_modulus": 1e300}, r"^material\.shear_modulus = 1e\+300: must be <= 1e\+13 Pa"),
    ({"material__B": 1e308}, r"^material\.B = 1e\+308: must be <= 0\.001 per Pa"),
    ({"material__mu_d": 1e308}, r"^material\.mu_d = 1e\+308: must be <= 10 "),
    ({"gravity__theta": 1e308}, r"^gravity\.theta = 1e\+308: must be > 0\.0 and <= 2\.0"),
    ({"aggregate__ke_over_pe_max": 1e308}, r"^aggregate\.ke_over_pe_max = 1e\+308: must be > 0\.0 and <= 1\.0"),
    ({"aggregate__separation_rate": 1e308}, r"^aggregate\.separation_rate = 1e\+308: must be >= 0\.0 and <= 10"),
    ({"solver__av_eta": 1e308}, r"^solver\.av_eta = 1e\+308: must be > 0\.0 and <= 1\.0"),
    ({"solver__beta": 1e308}, r"^solver\.beta = 1e\+308: must be >= 0\.0 and <= 20"),
    ({"pebbles__r_max": 1e6}, r"^pebbles\.r_max = 1e\+06 m: must not exceed the target's volume-equivalent radius 20 m"),
    ({"solver__dt_force": 1e300}, r"^solver\.dt_force = 1e\+300: must be >= 0\.0 and below 1e\+06 in magnitude"),
    ({"fill__backend": ["lattice"]}, r"^fill\.backend = \['lattice'\]: must be the name of a filler backend"),
    ({"fill__profile": ["solid-inside"]}, r"^fill\.profile = \['solid-inside'\]: must be"),
    ({"impact__lat_deg": 3.0}, r"^impact: give both lon_deg and lat_deg"),   # not "impact.impact:"
    ({"impact__direction": [1.0, 2.0]}, r"^impact\.direction = \[1\.0, 2\.0\]: must have 3 entries"),
    ({"excise__forced_pebble": {"radius": 1.0, "lon_deg": 1.0}}, r"^excise\.forced_pebble: give both"),
    ({"shape__edits": [{"type": ["level"], "radius": 3.0}]}, r"^shape\.edits\[0\]\.type = \['level'\]: must be"),
    ({"impact__speed": "x" * 20000}, r"^impact\.speed = 'x{30,}\.\.\.x+': longer than 4096 characters$"),
    ({"name": "a/b"}, r"^name = 'a/b': must be a non-empty string"),
    ({"seed": 2**70}, r"^seed = 1180591620717411303424: must be a 64-bit integer"),
])
def test_hostile_values_are_named(changes, match):
    with pytest.raises(InputError, match=match) as e:
        parse(_with(**changes))
    assert len(str(e.value)) <= 300


def test_nesting_and_long_keys_are_named():
    deep = 1
    for _ in range(500):
        deep = [deep]
    with pytest.raises(InputError, match=r"^impact\.speed: nested deeper than 16"):
        parse(_with(impact__speed=deep))
    with pytest.raises(InputError, match=r"^'pebbles\.kkk.*': key longer than 100 characters"):
        parse(_with(**{"pebbles__" + "k" * 20000: 1}))


def test_speed_just_below_c_is_accepted_by_the_options():
    """The limit is c itself (the options bound, not a rounder number): 1 m/s below c passes
    the option check (the run may still be refused for other reasons, not this key)."""
    from rubblebridge.projectile import ImpactOptions

    assert ImpactOptions.from_mapping({"radius": 3.0, "speed": 299792457.0}).speed == 299792457.0
    with pytest.raises(InputError, match="speed of light"):
        ImpactOptions.from_mapping({"radius": 3.0, "speed": 299792458.0}, where="impact")


def test_particle_count_against_memory(monkeypatch):
    """The count check uses the machine's memory: 7.0e3 particles of the quickstart need
    ~14 MiB at 2 KiB each, refused on a machine of 8 MiB, accepted here."""
    d = _with(excise__n_estimate=1000)
    parse(d)
    from rubblebridge.runfile import checks as runfile_checks

    monkeypatch.setattr(runfile_checks, "_physical_memory", lambda: 8 * 2**20)
    with pytest.raises(InputError, match=r"^fill\.dx = 1\.5 m with shape\.radius = 20 m: gives ~6\.9\d*e\+03 "
                                         r"particles .* more than this machine's 0\.0078\d* GiB"):
        parse(d)


def test_left_out_tables_give_the_stages_it_can_run():
    d = {"seed": 1, "pebbles": dict(BASE["pebbles"])}
    cfg = parse(d)
    assert cfg.stages == ("pebbles", "aggregate")
    assert list(cfg.missing) == ["excise"] and "[shape]" in cfg.missing["excise"]
    cfg = parse({k: v for k, v in BASE.items() if k not in ("impact", "solver", "gravity", "analysis")})
    assert cfg.stages == ("pebbles", "aggregate", "excise", "fill")
    assert cfg.blocked("fill") is None and cfg.blocked()[0] == "impact"
    assert parse(BASE).stages[-2:] == ("impact", "analysis") and parse(BASE).missing == {}
    with pytest.raises(InputError, match=r"impact\.speed = -1\.0"):   # a table given is validated in full
        parse({**d, "impact": {"radius": 1.0, "speed": -1.0}})


def test_check_loads_the_shape_and_checks_paths(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    garbage = tmp_path / "garbage.obj"
    garbage.write_text("this is not a mesh\n")
    d = _with(shape={"kind": "mesh", "path": str(garbage), "units": "m"})
    cfg = parse(d)  # the file exists and has a mesh extension: parse alone cannot tell
    with pytest.raises(InputError, match=r"^shape\.path = '.*garbage\.obj'"):
        runfile.check(cfg)
    with pytest.raises(InputError, match=r"^shape\.path = '.*README\.md': unknown mesh format '\.md'"):
        parse(_with(shape={"kind": "mesh", "path": str(INPUTS.parent / "README.md")}))
    with pytest.raises(InputError, match=r"^shape\.path = 'x{30,}\.\.\..*': longer than 4096"):
        parse(_with(shape={"kind": "mesh", "path": "x" * 5000 + ".obj"}))
    with pytest.raises(InputError, match=r"^shape\.path = 'x+\.\.\.x+\.obj': path too long"):
        parse(_with(shape={"kind": "mesh", "path": "x" * 300 + ".obj"}))
    for bad, match in [("/", "must name an archive file, not a folder"), (str(tmp_path), "is an existing folder")]:
        with pytest.raises(InputError, match=rf"^output\.path = '.*': {match}"):
            runfile.check(parse(_with(output={"path": bad})))
    with pytest.raises(InputError, match=r"^analysis\.gravity_backend = 'bogus': must be an installed gravity "
                                         r"backend or 'none'; installed: .*kdtree"):
        runfile.check(parse(_with(analysis__gravity_backend="bogus")))
    runfile.check(parse(_with(analysis__gravity_backend="none")))
    from rubblebridge.pipeline.campaign import check_campaign

    with pytest.raises(InputError, match=r"^campaign\.processes = 0: must be >= 1"):
        check_campaign(parse(_with(campaign={"vary": "impact.speed", "values": [1e3, 2e3], "processes": 0})))
    with pytest.raises(InputError, match=r"^campaign member impact\.speed = 400000000\.0: "
                                         r"impact\.speed = 400000000\.0: .*speed of light"):
        check_campaign(parse(_with(campaign={"vary": "impact.speed", "values": [1e3, 4e8]})))


@pytest.mark.parametrize("text, key, value", [
    ("impact.speed=3e3", "impact.speed", 3000.0), ("solver.backend=reference", "solver.backend", "reference"),
    ("impact.direction=[0, 1, 0]", "impact.direction", [0, 1, 0]), ("output.figures=false", "output.figures", False),
    ('name="a b"', "name", "a b"), ("pebbles.n=100", "pebbles.n", 100),
])
def test_parse_override(text, key, value):
    assert runfile.parse_override(text) == (key, value)


def test_parse_override_refuses_bad_keys():
    for bad in ("impact.speed", "=3", "impact..speed=3", "a b=1"):
        with pytest.raises(InputError, match=r"^--set .*: must be KEY=VALUE"):
            runfile.parse_override(bad)


def test_cli_set_overrides_and_stages(tmp_path):
    res = _cli("validate", str(QUICK), "--set", "impact.speed=4e8")
    assert res.returncode == 2 and "impact.speed = 400000000.0" in res.stderr and "speed of light" in res.stderr
    res = _cli("validate", str(QUICK), "--set", "impact.speed=2000", "--set", "solver.backend=reference")
    assert res.returncode == 0 and "solver=reference" in res.stdout, res.stderr
    assert "stages it can run: pebbles, aggregate, excise, fill, impact, analysis" in res.stdout
    p = tmp_path / "pile.toml"
    p.write_text("seed = 1\n[pebbles]\nn = 20\nalpha = 2.5\nr_min = 1.0\nr_max = 2.0\n")
    res = _cli("validate", str(p))
    assert res.returncode == 0 and "stages it can run: pebbles, aggregate; not excise: the run file has no [shape]" \
        in res.stdout, res.stdout + res.stderr
    res = _cli("run", str(p), "--until", "fill", "-o", str(tmp_path / "x.h5md"))
    assert res.returncode == 2 and "stage excise: the run file has no [shape] table" in res.stderr
    assert not (tmp_path / "x.h5md").exists()   # refused before anything ran


def test_cli_info_on_a_non_hdf5_file_exits_2(tmp_path):
    p = tmp_path / "notes.h5md"
    p.write_text("not an archive\n")
    res = _cli("info", str(p))
    assert res.returncode == 2 and "not an HDF5 file" in res.stderr and "Traceback" not in res.stderr
    res = _cli("info", "x" * 5000 + ".h5md")
    assert res.returncode == 2 and "File name too long" in res.stderr and len(res.stderr) < 300, res.stderr
    empty = tmp_path / "empty.toml"
    empty.write_text("")
    res = _cli("validate", str(empty))
    assert res.returncode == 2 and "stage pebbles: the run file has no [pebbles] table" in res.stderr


def test_read_toml_encodings(tmp_path):
    p = tmp_path / "r.toml"
    p.write_bytes(b"\xef\xbb\xbf" + QUICK.read_bytes())   # a byte-order mark is fine
    assert runfile.load(p).seed == BASE["seed"]
    p.write_bytes(QUICK.read_bytes().replace(b"[fill]\n", b"[fill]\n\xff"))
    with pytest.raises(InputError, match=r"line \d+ \(\[fill\]\): not UTF-8 text \(byte 0xff"):
        runfile.load(p)
    p.write_text("seed = " + "9" * 4400 + "\n")
    with pytest.raises(InputError, match=r"line 1 \(seed\): an integer of more than 4300 digits"):
        runfile.load(p)
    p.write_text("[impact]\nspeed = " + "{a = " * 600 + "1" + "}" * 600 + "\n")
    with pytest.raises(InputError, match=r"line 2 \(impact\.speed\): nested deeper than 16"):
        runfile.load(p)


def test_cli_run_reports_a_bad_mesh_before_anything_runs(tmp_path):
    garbage = tmp_path / "garbage.obj"
    garbage.write_text("v 0 0 0\nf 1 2 3\n")   # an .obj that is not a closed mesh
    out = tmp_path / "r.h5md"
    res = _cli("run", str(QUICK), "-o", str(out), "--set", "shape.radius=[]")
    assert res.returncode == 2 and "shape.radius = []: must be a number" in res.stderr, res.stderr  # TOML value
    text = re.sub(r'kind = "sphere"\nradius = 20\.0[^\n]*', f'kind = "mesh"\npath = "{garbage}"\nunits = "m"',
                  QUICK.read_text())
    assert str(garbage) in text
    p = tmp_path / "mesh.toml"
    p.write_text(text)
    res = _cli("run", str(p), "-o", str(out), "--no-progress")
    assert res.returncode == 2 and res.stderr.strip().splitlines()[-1].startswith(
        f"rubblebridge: error: shape.path = '{garbage}'"), res.stderr
    assert not out.exists()   # reported before the aggregation (nothing written)


# --------------------------------------------------------------------------- issue 27's cases


@pytest.mark.parametrize("override, match", [
    ('output.path="/proc/version"', "output.path = '/proc/version': an existing file that is not a run archive"),
    (f'output.path="{QUICK}"', "an existing file that is not a run archive (HDF5)"),
    ("impact.direction=[1e309, 1, 1]", "impact.direction[0] = inf: must be finite"),
])
def test_validate_refuses_what_run_refuses(override, match):
    """The same static checks as run: validate says exit 2 where run would (both one line)."""
    for cmd in ("validate", "run"):
        res = _cli(cmd, str(QUICK), "--set", override, *(("--until", "pebbles") if cmd == "run" else ()))
        lines = res.stderr.strip().splitlines()
        assert res.returncode == 2 and len(lines) == 1 and match in lines[0], (cmd, res.stderr)


def test_a_huge_direction_is_normalised_safely():
    from rubblebridge.projectile import ImpactOptions

    o = ImpactOptions.from_mapping({"radius": 2.0, "speed": 1e3, "direction": [1e308, 1e308, 1e308]}, where="impact")
    np.testing.assert_allclose(o.unit_direction(), np.full(3, 3 ** -0.5), rtol=1e-15)
    assert _cli("validate", str(QUICK), "--set", "impact.direction=[1e308, 1e308, 1e308]").returncode == 0


def test_error_lines_are_at_most_300_characters_with_their_prefix(tmp_path):
    long_key = "k" * 250
    path = tmp_path / "r.toml"
    path.write_text(QUICK.read_text() + f"\n[zz]\n{long_key} = 1\n")
    res = _cli("validate", str(path))
    line = res.stderr.strip().splitlines()
    assert res.returncode == 2 and len(line) == 1 and len(line[0]) <= 300, res.stderr
    assert line[0].startswith("rubblebridge: error: ")


def test_no_log_lines_before_a_refusal_of_a_file_with_shape_edits(tmp_path):
    """steins_sa (two mesh edits, each logged at INFO while a run applies them) with a bad
    [campaign] key: one line, the key named, nothing before it."""
    (tmp_path / "shapes").symlink_to(INPUTS / "shapes")   # its shape path is relative to the file
    path = tmp_path / "steins_bad_campaign.toml"
    path.write_text((INPUTS / "steins_sa.toml").read_text() + "\n[campaign]\nbogus_key = 1\n")
    res = _cli("validate", str(path))
    lines = res.stderr.strip().splitlines()
    assert res.returncode == 2 and len(lines) == 1 and "campaign.bogus_key: unknown key" in lines[0], res.stderr


@pytest.mark.parametrize("extra, names", [("\n[[pebbles]]\nx = 1\n", "[[pebbles]]"), ("\n[pebbles]\nx = 1\n", "[pebbles]")])
def test_a_table_declared_twice_is_named(tmp_path, extra, names):
    path = tmp_path / "r.toml"
    path.write_text(QUICK.read_text() + extra)
    res = _cli("validate", str(path))
    assert res.returncode == 2 and f"broken TOML at {names}:" in res.stderr, res.stderr
