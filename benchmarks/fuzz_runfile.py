"""Fuzz the run-file validation with mutated copies of the shipped run files.

Every mutated file is handed to ``rubblebridge validate`` (in-process, through
``rubblebridge.cli.main``, for speed; a sample also through the real CLI in a
subprocess). The properties checked for every file:

* no traceback and never exit 1 (a runtime failure): bad input is exit 2;
* exit 2 prints one error line whose message names the key it is about
  (``impact.speed``, ``[bogus]``, ``line 12`` of a file that is not TOML) and has
  at most 300 characters;
* mutations that are invalid by construction (speed above c, a non-mesh shape
  file, a 4300-digit integer, ...) are refused; those valid by construction (a
  byte-order mark, CRLF line ends) pass.

Mutation kinds: types, ranges, huge integers, nesting, paths, encodings, tables,
backends, names, physical plausibility, campaign tables, combinations.

    python benchmarks/fuzz_runfile.py --n 2000 --seed 0 --cli-sample 60 [--json out.json]

Exit status 0 when every property holds, 1 otherwise (the failures are printed).
"""

from __future__ import annotations

import argparse
import contextlib
import copy
import io
import json
import math
import os
import random
import re
import subprocess
import sys
import tempfile
import time
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

ROOT = Path(__file__).resolve().parent.parent
INPUTS = ROOT / "inputs"
MESSAGE_LIMIT = 300


# --------------------------------------------------------------------------- a small TOML writer


@dataclass(frozen=True)
class Raw:
    """A value written as given (huge integers, deep nesting, dates)."""

    text: str


_BARE = re.compile(r"[A-Za-z0-9_-]+")


def _key(k: str) -> str:
    return k if _BARE.fullmatch(k) else _string(k)


def _string(s: str) -> str:
    out = []
    for ch in s:
        if ch in '"\\':
            out.append("\\" + ch)
        elif ord(ch) < 0x20 or ord(ch) == 0x7F:
            out.append(f"\\u{ord(ch):04x}")
        else:
            out.append(ch)
    return '"' + "".join(out) + '"'


def value_text(v: Any) -> str:
    if isinstance(v, Raw):
        return v.text
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return _string(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(value_text(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{_key(k)} = {value_text(x)}" for k, x in v.items()) + "}"
    raise TypeError(type(v))


def emit(data: dict) -> str:
    """TOML text of ``data``: top-level scalars first, then one [table] per dict."""
    lines = [f"{_key(k)} = {value_text(v)}" for k, v in data.items() if not isinstance(v, dict)]
    for k, v in data.items():
        if isinstance(v, dict):
            lines.append(f"\n[{_key(k)}]")
            lines += [f"{_key(kk)} = {value_text(vv)}" for kk, vv in v.items()]
    return "\n".join(lines) + "\n"


# --------------------------------------------------------------------------- mutations


@dataclass
class Mutation:
    """One mutated run file: ``content`` (str, or bytes for encodings), the keys a
    refusal must name (any one of them), what is expected ('invalid', 'valid', 'any')."""

    kind: str
    base: str
    content: str | bytes
    keys: list[str]
    expect: str = "any"
    note: str = ""


@dataclass
class Outcome:
    mutation: Mutation
    rc: int
    message: str
    lines: int
    problems: list[str] = field(default_factory=list)


def _scalar_keys(data: dict) -> list[tuple[str, str]]:
    return [(s, k) for s, t in data.items() if isinstance(t, dict) for k, v in t.items()
            if not isinstance(v, (dict, list))]


def _numeric_keys(data: dict) -> list[tuple[str, str]]:
    return [(s, k) for s, k in _scalar_keys(data) if isinstance(data[s][k], (int, float))
            and not isinstance(data[s][k], bool)]


TYPE_POOL = ["abc", "", True, False, [1, 2], [], [[1]], {"a": 1}, Raw("1979-05-27T07:32:00Z"),
             Raw("07:32:00"), 1, 1.5, -0.0, "3000.0", ["x"]]
RANGE_POOL = [-1, 0, -1e-300, 1e308, 1.7e308, 1e-308, float("nan"), float("inf"), float("-inf"),
              2**63, -(2**63) - 1, 2**64, 10**30, Raw("1" + "0" * 400), Raw("-" + "9" * 400), 3e8, 1e12, 1e-12,
              Raw("1e400"), Raw("0x7fffffffffffffff"), Raw("0o777"), Raw("0b101")]
INVALID_RANGE = {"nan", "inf", "-inf", str(2**63), str(-(2**63) - 1), str(2**64), "1" + "0" * 400,
                 "-" + "9" * 400, "1e400"}
NAME_KEYS = [("material", "name"), ("fill", "profile"), ("fill", "lattice"), ("shape", "kind"), ("shape", "units"),
             ("excise", "centre"), ("impact", "lattice"), ("analysis", "damage_proxy"), ("aggregate", "gravity"),
             ("fill", "body"), ("fill", "contact_zones"), ("material", "eos"), ("material", "strength")]
NAME_POOL = [["olivine"], [["olivine"]], {"a": 1}, 5, 2.5, True, "OLIVINE", "", "x" * 20000,
             Raw("[" * 50 + '"a"' + "]" * 50)]
BACKEND_SECTIONS = ["aggregate", "fill", "solver", "gravity"]
BACKEND_POOL = ["bogus", ["lattice"], 3, "", "a" * 5000, {"name": "x"}, Raw("[" * 500 + "]" * 500), True]


class Mutator:
    def __init__(self, rng: random.Random, workdir: Path):
        self.rng = rng
        self.work = workdir
        self.bases = {p.name: (p.read_text(), tomllib.loads(p.read_text())) for p in sorted(INPUTS.glob("*.toml"))}
        (workdir / "garbage.obj").write_text("this is not a mesh\nv 1 2\nf 1 2 3 4 5\n")
        (workdir / "empty.obj").write_text("")
        (workdir / "binary.stl").write_bytes(bytes(range(256)) * 8)
        (workdir / "flat.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
        (workdir / "nan.obj").write_text("v nan 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf 1 2 3\nf 1 3 4\nf 1 4 2\nf 2 4 3\n")
        (workdir / "a_folder").mkdir(exist_ok=True)
        self.kinds: list[tuple[str, Callable[[str, str, dict], Mutation]]] = [
            ("type", self.m_type), ("range", self.m_range), ("huge_int", self.m_huge_int),
            ("nesting", self.m_nesting), ("shape_path", self.m_shape_path), ("output_path", self.m_output_path),
            ("run_name", self.m_name), ("encoding", self.m_encoding), ("tables", self.m_tables),
            ("backend", self.m_backend), ("names", self.m_names), ("physics", self.m_physics),
            ("campaign", self.m_campaign), ("combination", self.m_combination), ("long_value", self.m_long_value),
            ("nested_tables", self.m_nested_tables), ("vectors", self.m_vectors), ("any_leaf", self.m_any_leaf),
            ("float_ceiling", self.m_float_ceiling), ("array_table", self.m_array_table),
        ]

    def make(self) -> Mutation:
        base = self.rng.choice(sorted(self.bases))
        text, data = self.bases[base]
        kind, fn = self.rng.choice(self.kinds)
        m = fn(base, text, copy.deepcopy(data))
        m.kind, m.base = kind, base
        return m

    # -- value mutations ---------------------------------------------------------
    def _set(self, data: dict, sec: str, key: str, value: Any) -> str:
        data.setdefault(sec, {})
        if not isinstance(data[sec], dict):
            data[sec] = {}
        data[sec][key] = value
        return emit(data)

    def m_type(self, base, text, data) -> Mutation:
        sec, key = self.rng.choice(_scalar_keys(data))
        v = self.rng.choice(TYPE_POOL)
        old = data[sec][key]
        expect = "invalid" if isinstance(v, Raw) or (type(v) is not type(old) and not (
            isinstance(old, float) and type(v) is int)) else "any"
        return Mutation("", "", self._set(data, sec, key, v), [f"{sec}.{key}"], expect, f"{sec}.{key} = {value_text(v)[:40]}")

    def m_range(self, base, text, data) -> Mutation:
        sec, key = self.rng.choice(_numeric_keys(data))
        v = self.rng.choice(RANGE_POOL)
        vt = value_text(v)
        expect = "invalid" if vt in INVALID_RANGE else "any"
        return Mutation("", "", self._set(data, sec, key, v), [f"{sec}.{key}"], expect, f"{sec}.{key} = {vt[:40]}")

    def m_huge_int(self, base, text, data) -> Mutation:
        sec, key = self.rng.choice(_scalar_keys(data))
        digits = self.rng.choice([4299, 4300, 4301, 5000, 20000])
        sign = self.rng.choice(["", "-", "+"])
        v = Raw(sign + "9" * digits)
        return Mutation("", "", self._set(data, sec, key, v), [f"{sec}.{key}"], "invalid",
                        f"{sec}.{key} = {digits}-digit integer")

    def m_nesting(self, base, text, data) -> Mutation:
        depth = self.rng.choice([17, 50, 200, 500, 1000, 5000])
        form = self.rng.choice(["array", "inline", "header"])
        if form == "header":
            sec = self.rng.choice([s for s in data if isinstance(data[s], dict)])
            header = "[" + ".".join([sec] + [f"t{i}" for i in range(depth)]) + "]\nx = 1\n"
            return Mutation("", "", emit(data) + "\n" + header, [sec], "invalid", f"[{sec}.t0...t{depth}]")
        sec, key = self.rng.choice(_scalar_keys(data))
        v = Raw("[" * depth + "1" + "]" * depth) if form == "array" else Raw("{a = " * depth + "1" + "}" * depth)
        return Mutation("", "", self._set(data, sec, key, v), [f"{sec}.{key}"], "invalid",
                        f"{sec}.{key} = {form} nested {depth} deep")

    def m_shape_path(self, base, text, data) -> Mutation:
        w = self.work
        choices = [("x" * 5000 + ".obj", "invalid"), ("a/" * 2000 + "x.obj", "invalid"),
                   ("no_such_mesh.obj", "invalid"), (str(ROOT / "README.md"), "invalid"),
                   (str(INPUTS / "quickstart.toml"), "invalid"), ("/proc/version", "invalid"), (str(INPUTS / "shapes"), "invalid"),
                   (str(w / "garbage.obj"), "invalid"), (str(w / "empty.obj"), "invalid"),
                   (str(w / "binary.stl"), "invalid"), (str(w / "flat.obj"), "invalid"), (str(w / "nan.obj"), "invalid"),
                   (str(w / "a_folder"), "invalid"), ("/dev/null", "invalid"), ("bad\nname.obj", "invalid"),
                   ("", "invalid"), ("shapes/" + "b" * 300 + ".obj", "invalid"),
                   (str(INPUTS / "shapes" / "bennu_radar_nolan2013.lbl"), "invalid"),
                   (["shapes/x.obj"], "invalid"), (5, "invalid")]
        path, expect = self.rng.choice(choices)
        data["shape"] = {"kind": "mesh", "path": path, "units": "m", "scale_to_radius": 30.0}
        return Mutation("", "", emit(data), ["shape.path", "shape"], expect, f"shape.path = {value_text(path)[:60]}")

    def m_output_path(self, base, text, data) -> Mutation:
        choices = [("/", "invalid"), (".", "invalid"), (str(self.work / "a_folder"), "invalid"),
                   (str(INPUTS), "invalid"), ("y" * 5000 + ".h5md", "invalid"),
                   (str(ROOT / "README.md") + "/x.h5md", "invalid"), ("runs/", "invalid"),
                   (["runs/x.h5md"], "invalid"), (3, "invalid"), (str(self.work / "ok.h5md"), "valid")]
        path, expect = self.rng.choice(choices)
        data.setdefault("output", {})["path"] = path
        if not isinstance(data["output"], dict):
            data["output"] = {"path": path}
        return Mutation("", "", emit(data), ["output.path", "output"], expect, f"output.path = {value_text(path)[:60]}")

    def m_name(self, base, text, data) -> Mutation:
        choices = [("a/b", "invalid"), ("", "invalid"), ("n" * 5000, "invalid"), ("x\ny", "invalid"),
                   (["quickstart"], "invalid"), (7, "invalid"), ("..\\x", "invalid"), ("Ünïcödé_ok", "valid")]
        v, expect = self.rng.choice(choices)
        data["name"] = v
        return Mutation("", "", emit(data), ["name"], expect, f"name = {value_text(v)[:40]}")

    def m_long_value(self, base, text, data) -> Mutation:
        sec, key = self.rng.choice(_scalar_keys(data))
        n = self.rng.choice([5000, 20000, 100000])
        v = self.rng.choice(["z" * n, "é" * n, [1.0] * (n // 10)])
        return Mutation("", "", self._set(data, sec, key, v), [f"{sec}.{key}"], "invalid",
                        f"{sec}.{key} = {type(v).__name__} of {len(v)}")

    # -- file-level mutations ----------------------------------------------------
    def m_encoding(self, base, text, data) -> Mutation:
        raw = text.encode()
        form = self.rng.choice(["bom", "crlf", "bad_byte", "bad_byte_in_string", "utf16", "latin1", "nul",
                                "surrogate", "truncated_utf8", "unicode_comment"])
        lines = raw.split(b"\n")
        i = self.rng.randrange(len(lines))
        if form == "bom":
            return Mutation("", "", b"\xef\xbb\xbf" + raw, [], "valid", "UTF-8 BOM")
        if form == "crlf":
            return Mutation("", "", raw.replace(b"\n", b"\r\n"), [], "valid", "CRLF")
        if form == "unicode_comment":
            lines[i] += " # größe ± 5 µm".encode()
            return Mutation("", "", b"\n".join(lines), [], "valid", "UTF-8 comment")
        if form == "utf16":
            return Mutation("", "", text.encode("utf-16"), ["line"], "invalid", "UTF-16")
        bad = {"bad_byte": b"\xff", "bad_byte_in_string": b"\xc3\x28", "latin1": "é".encode("latin-1"),
               "nul": b"\x00", "surrogate": b"\xed\xa0\x80", "truncated_utf8": b"\xe2\x82"}[form]
        if form == "bad_byte_in_string" and b'"' in raw:
            j = raw.index(b'"') + 1
            content = raw[:j] + bad + raw[j:]
        else:
            pos = self.rng.randrange(len(lines[i]) + 1)
            lines[i] = lines[i][:pos] + bad + lines[i][pos:]
            content = b"\n".join(lines)
        return Mutation("", "", content, ["line"], "invalid", form)

    def m_tables(self, base, text, data) -> Mutation:
        form = self.rng.choice(["drop", "unknown_table", "duplicate", "scalar", "array_of_tables", "unknown_key",
                                "long_key", "empty_file", "top_level_list", "dotted_conflict", "table_in_table"])
        secs = [s for s in data if isinstance(data[s], dict)]
        sec = self.rng.choice(secs)
        if form == "drop":
            del data[sec]
            return Mutation("", "", emit(data), [sec], "any", f"no [{sec}]")
        if form == "unknown_table":
            data["bogus_table"] = {"a": 1}
            return Mutation("", "", emit(data), ["bogus_table"], "invalid", "[bogus_table]")
        if form == "duplicate":
            return Mutation("", "", emit(data) + f"\n[{sec}]\nzz = 1\n", ["line"], "invalid", f"[{sec}] twice")
        if form == "scalar":
            data[sec] = self.rng.choice([3, "x", [1, 2], True])
            return Mutation("", "", emit(data), [sec], "invalid", f"{sec} = scalar")
        if form == "array_of_tables":
            t = data.pop(sec)
            return Mutation("", "", emit(data) + f"\n[[{sec}]]\n" + "".join(
                f"{_key(k)} = {value_text(v)}\n" for k, v in t.items()), [sec], "invalid", f"[[{sec}]]")
        if form == "unknown_key":
            data[sec]["colour_zz"] = 1
            return Mutation("", "", emit(data), [f"{sec}.colour_zz"], "invalid", f"{sec}.colour_zz")
        if form == "long_key":
            data[sec]["k" * 20000] = 1
            return Mutation("", "", emit(data), [sec], "invalid", f"{sec}.<20000-char key>")
        if form == "empty_file":
            return Mutation("", "", "", [], "any", "empty file")
        if form == "top_level_list":
            return Mutation("", "", emit(data) + "", [], "any", "unchanged")
        if form == "dotted_conflict":
            return Mutation("", "", emit(data).replace(f"[{sec}]", f"[{sec}]\nzz = 1\nzz.q = 2", 1), ["line"],
                            "invalid", "key redefined")
        data[sec]["sub"] = {"a": {"b": 1}}
        return Mutation("", "", emit(data), [f"{sec}.sub", sec], "invalid", f"{sec}.sub table")

    def m_backend(self, base, text, data) -> Mutation:
        if self.rng.random() < 0.3:
            v = self.rng.choice(["bogus", ["kdtree"], 3, "", "none", "direct", "k" * 5000])
            expect = "valid" if v in ("none", "direct") else "invalid"
            return Mutation("", "", self._set(data, "analysis", "gravity_backend", v), ["analysis.gravity_backend"],
                            expect, f"analysis.gravity_backend = {value_text(v)[:40]}")
        sec = self.rng.choice(BACKEND_SECTIONS)
        v = self.rng.choice(BACKEND_POOL)
        return Mutation("", "", self._set(data, sec, "backend", v), [f"{sec}.backend", sec], "invalid",
                        f"{sec}.backend = {value_text(v)[:40]}")

    def m_names(self, base, text, data) -> Mutation:
        sec, key = self.rng.choice(NAME_KEYS)
        v = self.rng.choice(NAME_POOL)
        if sec == "material" and key == "name" and v == "OLIVINE":
            pass
        return Mutation("", "", self._set(data, sec, key, v), [f"{sec}.{key}", sec], "invalid",
                        f"{sec}.{key} = {value_text(v)[:40]}")

    def m_physics(self, base, text, data) -> Mutation:
        choices = [("impact", "speed", 3e8), ("impact", "speed", 299792458.0), ("impact", "speed", 1e9),
                   ("impact", "speed", 1e308), ("pebbles", "v_min", 3.1e8), ("fill", "dx", 1e-6),
                   ("fill", "dx", 1e-300), ("shape", "radius", 1e7), ("shape", "radius", 1e308),
                   ("pebbles", "n", 10**10), ("pebbles", "n", 2**40), ("impact", "radius", 1e6),
                   ("excise", "n_estimate", 10**12), ("solver", "t_end", 1e300), ("material", "rho0", 1e300),
                   ("material", "C1", 4e8), ("material", "shear_modulus", 1e308), ("pebbles", "r_max", 1e308),
                   ("pebbles", "r_min", 1e-320), ("gravity", "theta", 1e308), ("impact", "height", 1e300),
                   ("solver", "max_steps", 2**63), ("solver", "n_snapshots", 2**62), ("aggregate", "t_max", 1e300),
                   ("shape", "scale_to_volume", 1e300), ("pebbles", "density", 1e30)]
        sec, key, v = self.rng.choice(choices)
        if sec == "shape" and key == "radius":
            data["shape"] = {"kind": "sphere", "radius": v}
        elif sec == "shape":
            data["shape"] = {"kind": "sphere", "radius": 30.0, key: v}
        else:
            self._set(data, sec, key, v)
        keys = [f"{sec}.{key}"]
        if sec in ("shape", "fill", "impact") and key in ("radius", "dx", "scale_to_volume"):
            keys += ["fill.dx", "impact.radius", "shape.radius", "shape.scale_to_volume"]
        if sec == "material":
            keys += ["material"]
        expect = "invalid"
        if (sec, key) in (("solver", "max_steps"), ("solver", "n_snapshots"), ("gravity", "theta")):
            expect = "any"   # within the 64-bit range; their own bounds decide
        return Mutation("", "", emit(data), keys, expect, f"{sec}.{key} = {v!r}"[:60])

    #: float options that once took 1e308 (issue 27) and the material constants: all refused now
    CEILING_KEYS = [("gravity", "theta"), ("aggregate", "ke_over_pe_max"), ("aggregate", "separation_rate"),
                    ("solver", "av_eta"), ("solver", "beta"), ("solver", "alpha"), ("material", "B"),
                    ("material", "mu_d"), ("material", "mu_i"), ("material", "Y_M"), ("material", "S1"),
                    ("material", "gamma"), ("material", "C1"), ("analysis", "link_length_factor"),
                    ("pebbles", "alpha"), ("pebbles", "r_max"), ("aggregate", "rattle_factor"),
                    ("aggregate", "project_above"), ("solver", "dt_force"), ("solver", "box_padding")]

    def m_float_ceiling(self, base, text, data) -> Mutation:
        sec, key = self.rng.choice(self.CEILING_KEYS)
        v = self.rng.choice([1e308, 1.7e308, 1e30, 1e7])
        if sec not in data or not isinstance(data[sec], dict):
            data[sec] = {}
        data[sec][key] = v
        keys = [f"{sec}.{key}", sec]
        return Mutation("", "", emit(data), keys, "invalid" if sec in data else "any", f"{sec}.{key} = {v!r}")

    def m_array_table(self, base, text, data) -> Mutation:
        """``[[table]]`` after ``[table]`` (or the reverse): tomllib's error must name the table."""
        sec = self.rng.choice([k for k, v in data.items() if isinstance(v, dict)] or ["pebbles"])
        extra = f"\n[[{sec}]]\nx = 1\n" if self.rng.random() < 0.5 else f"\n[{sec}]\nx = 1\n"
        return Mutation("", "", text + extra, [f"[[{sec}]]", f"[{sec}]", sec], "invalid", f"[[{sec}]] again")

    def m_campaign(self, base, text, data) -> Mutation:
        camp = data.get("campaign") if isinstance(data.get("campaign"), dict) else {
            "vary": "impact.speed", "values": [300.0, 1000.0, 3000.0]}
        choices = [("vary", "bogus.key", "invalid"), ("vary", "nodots", "invalid"), ("vary", 5, "invalid"),
                   ("values", [1.0], "invalid"), ("values", ["a", "b"], "invalid"), ("values", [1.0, 1.0], "invalid"),
                   ("values", [1000.0, 4e8], "invalid"), ("processes", 10**6, "invalid"), ("processes", 0, "invalid"),
                   ("processes", 2**64, "invalid"), ("level", 1.5, "invalid"), ("name", "a/b", "invalid"),
                   ("colour", 1, "invalid"), ("vary", "impact.radius", "any"), ("values", [1e308, 2e308], "invalid")]
        key, v, expect = self.rng.choice(choices)
        camp = dict(camp)
        camp[key] = v
        if "impact" not in data and key == "vary":
            expect = "any"
        data["campaign"] = camp
        keys = [f"campaign.{key}", "campaign"]
        if key == "values":
            keys.append(str(camp.get("vary")))
        if key == "vary" and isinstance(v, str) and "." in v:
            keys.append(v)
        return Mutation("", "", emit(data), keys, expect, f"campaign.{key} = {value_text(v)[:40]}")

    def m_nested_tables(self, base, text, data) -> Mutation:
        """shape.edits entries and excise.forced_pebble: tables inside tables."""
        good_edit = {"type": "crater_fill", "lon_deg": 10.0, "lat_deg": 20.0, "radius": 8.0}
        if self.rng.random() < 0.5:
            key = self.rng.choice(["type", "type", "type", "lon_deg", "lat_deg", "radius", "centre", "blend",
                                   "rim_width", "lift", "raise_only", "zz"])
            extra = [["crater_fill"], "LEVEL", [0.0, 0.0, 0.0], [1e308] * 3, {"a": 1}, ["level", "x"]]
            v = self.rng.choice(TYPE_POOL + RANGE_POOL + extra * 4)
            edit = dict(good_edit)
            edit[key] = v
            edits = self.rng.choice([[edit], edit, [[edit]], "crater_fill", [good_edit, 3], [{}]])
            data["shape"] = {"kind": "sphere", "radius": 30.0, "edits": edits}
            return Mutation("", "", emit(data), ["shape.edits", "shape"], "any",
                            f"shape.edits {key} = {value_text(v)[:30]}")
        fp = {"radius": 3.0, "lon_deg": 0.0, "lat_deg": 0.0}
        key = self.rng.choice(["radius", "lon_deg", "lat_deg", "direction", "depth", "along", "zz"])
        fp[key] = self.rng.choice(TYPE_POOL + RANGE_POOL + [["normal"], [0.0, 0.0, 0.0], [1.0, 0.0], {"a": 1}] * 3)
        data.setdefault("excise", {})
        if not isinstance(data["excise"], dict):
            data["excise"] = {}
        data["excise"]["forced_pebble"] = self.rng.choice([fp, [fp], 3, "pebble"])
        return Mutation("", "", emit(data), ["excise.forced_pebble", "excise"], "any",
                        f"excise.forced_pebble.{key} = {value_text(fp[key])[:30]}")

    def m_vectors(self, base, text, data) -> Mutation:
        sec, key = self.rng.choice([("impact", "direction"), ("excise", "centre"), ("shape", "semi_axes"),
                                    ("shape", "rotation_deg"), ("analysis", "band_displacement"),
                                    ("analysis", "fit_mass_range_kg")])
        v = self.rng.choice([[0.0, 0.0, 0.0], [1.0, 2.0], [1.0, 2.0, 3.0, 4.0], ["a", 1, 2], [1e308, 1e308, 1e308],
                             [float("nan"), 0, 1], [[1.0], 2.0, 3.0], [2**64, 0, 0], "1,0,0", 1.0, [True, 0, 0],
                             [1.0, -1.0], [-1.0, 1.0], [0.5, 0.1], {"x": 1}])
        if sec == "shape":
            data["shape"] = {"kind": "ellipsoid", "semi_axes": [30.0, 25.0, 20.0], key: v}
        else:
            self._set(data, sec, key, v)
        return Mutation("", "", emit(data), [f"{sec}.{key}", sec], "any", f"{sec}.{key} = {value_text(v)[:40]}")

    def m_any_leaf(self, base, text, data) -> Mutation:
        """Any value anywhere (list entries and tables in tables included) -> a random value."""
        leaves: list[tuple[Any, Any, str]] = []   # (container, index/key, dotted key)

        def walk(node: Any, key: str) -> None:
            items = node.items() if isinstance(node, dict) else enumerate(node)
            for k, v in items:
                sub = f"{key}.{k}" if isinstance(node, dict) and key else (k if isinstance(node, dict) else f"{key}[{k}]")
                leaves.append((node, k, sub))
                if isinstance(v, (dict, list)):
                    walk(v, sub)

        walk(data, "")
        node, k, key = self.rng.choice(leaves)
        node[k] = self.rng.choice(TYPE_POOL + RANGE_POOL + NAME_POOL + [None])
        if node[k] is None:  # dropped
            node.pop(k)
        top = re.split(r"[.\[]", key)[0]
        parts = [p for p in re.split(r"\.|\[\d+\]", key) if p]
        keys = [key, top] + [f"{top}.{p}" for p in parts[1:]]
        return Mutation("", "", emit(data), keys, "any", f"{key} changed")

    def m_combination(self, base, text, data) -> Mutation:
        keys, notes = [], []
        for _ in range(self.rng.randint(2, 4)):
            sec, key = self.rng.choice(_scalar_keys(data))
            v = self.rng.choice(TYPE_POOL + RANGE_POOL)
            data[sec][key] = v
            keys.append(f"{sec}.{key}")
            notes.append(f"{sec}.{key}")
        return Mutation("", "", emit(data), keys, "any", ", ".join(notes))


# --------------------------------------------------------------------------- checks


def names_key(message: str, keys: list[str]) -> bool:
    """The message names one of ``keys``: the dotted key itself, its table plus its leaf
    (a cross-field check: ``pebbles.r_max ... r_min``), or ``line N`` for file-level keys."""
    if not keys:
        return bool(re.match(r"[\w\[\].\-/]+", message))
    for k in keys:
        if k == "line":
            if re.search(r"line \d+", message):
                return True
            continue
        if k in message:
            return True
        sec, _, leaf = k.partition(".")
        if leaf and re.search(rf"\b{re.escape(sec)}\b", message) and re.search(rf"\b{re.escape(leaf)}\b", message):
            return True
        if not leaf and re.search(rf"(\[|\b){re.escape(sec)}(\]|\b)", message):
            return True
    return False


def judge(m: Mutation, rc: int, stderr: str) -> Outcome:
    errs = [ln for ln in stderr.splitlines() if ln.startswith("rubblebridge: ")]
    msg = errs[-1].split(": ", 2)[-1] if errs else ""
    out = Outcome(m, rc, msg, len(errs))
    lines = [ln for ln in stderr.splitlines() if ln.strip()]
    if rc == 2 and len(lines) > 1:
        out.problems.append(f"{len(lines) - 1} other lines before the error (log lines)")
    if rc == 2 and lines and len(lines[-1]) > MESSAGE_LIMIT:
        out.problems.append(f"error line of {len(lines[-1])} characters with its prefix")
    if "Traceback" in stderr:
        out.problems.append("traceback")
    if rc == 1:
        out.problems.append("exit 1")
    if rc not in (0, 1, 2):
        out.problems.append(f"exit {rc}")
    if rc == 2:
        if len(errs) != 1:
            out.problems.append(f"{len(errs)} error lines")
        if len(msg) > MESSAGE_LIMIT:
            out.problems.append(f"message of {len(msg)} characters")
        if not names_key(msg, m.keys):
            out.problems.append("message does not name the key")
    if m.expect == "invalid" and rc == 0:
        out.problems.append("invalid file accepted")
    if m.expect == "valid" and rc != 0:
        out.problems.append("valid file refused")
    return out


def write(m: Mutation, path: Path) -> None:
    if isinstance(m.content, bytes):
        path.write_bytes(m.content)
    else:
        path.write_bytes(m.content.encode("utf-8", "surrogatepass"))


def validate_in_process(path: Path) -> tuple[int, str]:
    from rubblebridge import cli

    err, out = io.StringIO(), io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(out):
        try:
            rc = cli.main(["validate", str(path)])
        except SystemExit as e:
            rc = int(e.code or 0)
        except BaseException as e:  # an escaped exception is a traceback
            import traceback

            traceback.print_exc(file=err)
            rc = 1
    return rc, err.getvalue()


def validate_cli(path: Path) -> tuple[int, str]:
    r = subprocess.run([sys.executable, "-m", "rubblebridge", "-q", "validate", str(path)], capture_output=True,
                       text=True, errors="replace", timeout=120)
    return r.returncode, r.stderr


def setup_workdir(workdir: Path) -> None:
    """Mutated files live in ``workdir``, next to a link to the shipped shapes."""
    link = workdir / "shapes"
    if not link.exists():
        link.symlink_to(INPUTS / "shapes", target_is_directory=True)


def fuzz(n: int, seed: int = 0, cli_sample: int = 0, workdir: Path | None = None,
         log: Callable[[str], None] | None = None) -> dict:
    """Run ``n`` mutations (deterministic for a seed); ``cli_sample`` of them also through the CLI
    subprocess. Returns counts and the failing outcomes."""
    import logging

    rb_log = logging.getLogger("rubblebridge")
    level = rb_log.level
    rb_log.setLevel(logging.ERROR)  # resolution warnings are not under test (restored at the end)
    tmp = None
    if workdir is None:
        tmp = tempfile.TemporaryDirectory(prefix="rb_fuzz_")
        workdir = Path(tmp.name)
    setup_workdir(workdir)
    cwd = os.getcwd()
    os.chdir(workdir)   # default archive paths (runs/<name>.h5md) resolve here
    try:
        return _fuzz(n, seed, cli_sample, workdir, log)
    finally:
        os.chdir(cwd)
        rb_log.setLevel(level)
        if tmp is not None:
            tmp.cleanup()


def _fuzz(n: int, seed: int, cli_sample: int, workdir: Path, log) -> dict:
    """The mutation loop of :func:`fuzz` (in the prepared working folder)."""
    rng = random.Random(seed)
    mut = Mutator(rng, workdir)
    sample = set(random.Random(seed + 1).sample(range(n), min(cli_sample, n)))
    results: list[Outcome] = []
    cli_mismatch: list[str] = []
    by_kind: dict[str, dict[str, int]] = {}
    t0 = time.perf_counter()
    for i in range(n):
        m = mut.make()
        path = workdir / f"run_{i:05d}.toml"
        write(m, path)
        rc, err = validate_in_process(path)
        o = judge(m, rc, err)
        if i in sample:
            rc2, err2 = validate_cli(path)
            o2 = judge(m, rc2, err2)
            if rc2 != rc:
                cli_mismatch.append(f"{path.name}: in-process exit {rc}, CLI exit {rc2}")
            o.problems += [f"cli: {p}" for p in o2.problems]
        k = by_kind.setdefault(m.kind, {"n": 0, "exit0": 0, "exit2": 0, "failed": 0})
        k["n"] += 1
        k["exit0" if rc == 0 else "exit2" if rc == 2 else "failed"] += 1
        results.append(o)
        path.unlink()
        if log and (i + 1) % 250 == 0:
            log(f"{i + 1}/{n} files, {time.perf_counter() - t0:.0f} s")
    bad = [o for o in results if o.problems]
    msgs = [o.message for o in results if o.rc == 2]
    summary = {
        "files": n, "seed": seed, "seconds": round(time.perf_counter() - t0, 1),
        "exit0": sum(o.rc == 0 for o in results), "exit2": sum(o.rc == 2 for o in results),
        "exit1": sum(o.rc == 1 for o in results),
        "other_exit": sum(o.rc not in (0, 1, 2) for o in results),
        "tracebacks": sum("traceback" in o.problems or "cli: traceback" in o.problems for o in results),
        "unnamed_key": sum(any("name the key" in p for p in o.problems) for o in results),
        "too_long": sum(any("characters" in p for p in o.problems) for o in results),
        "invalid_accepted": sum(any("invalid file accepted" in p for p in o.problems) for o in results),
        "valid_refused": sum(any("valid file refused" in p for p in o.problems) for o in results),
        "expected_invalid": sum(o.mutation.expect == "invalid" for o in results),
        "longest_message": max(map(len, msgs), default=0),
        "cli_sample": len(sample), "cli_mismatch": cli_mismatch,
        "by_kind": by_kind,
        "failures": [{"kind": o.mutation.kind, "base": o.mutation.base, "note": o.mutation.note, "rc": o.rc,
                      "message": o.message[:400], "problems": o.problems} for o in bad],
    }
    return summary


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=int, default=2000, help="mutated files")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--cli-sample", type=int, default=60, help="files also run through the CLI subprocess")
    ap.add_argument("--json", help="write the summary here")
    args = ap.parse_args(argv)
    s = fuzz(args.n, args.seed, args.cli_sample, log=lambda t: print(t, file=sys.stderr, flush=True))
    if args.json:
        Path(args.json).write_text(json.dumps(s, indent=1))
    for f in s["failures"][:60]:
        print(f"FAIL {f['kind']:<12} {f['base']:<26} {f['note'][:60]!r}: rc {f['rc']} {f['problems']} "
              f"{f['message'][:200]!r}")
    print(json.dumps({k: v for k, v in s.items() if k not in ("failures", "by_kind")}, indent=1))
    print("by kind:", json.dumps(s["by_kind"]))
    return 0 if not s["failures"] and not s["cli_mismatch"] else 1


if __name__ == "__main__":
    sys.exit(main())
