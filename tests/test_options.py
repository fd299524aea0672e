"""Options dataclasses: strict, messages name key, value and range."""

from dataclasses import dataclass
from typing import Literal

import pytest

from rubblebridge.errors import InputError
from rubblebridge.options import Options, opt


@dataclass(frozen=True)
class Demo(Options):
    theta: float = opt(0.6, gt=0.0, le=2.0, doc="opening angle")
    n: int = opt(8, ge=1)
    mode: Literal["a", "b"] = opt("a")
    axes: tuple[float, float, float] = opt((1.0, 1.0, 1.0), gt=0.0)
    flag: bool = opt(False)
    name: str | None = opt(None)

    def validate(self):
        if self.mode == "b" and self.n < 2:
            raise InputError(f"n = {self.n}: must be >= 2 when mode = 'b'")


def test_defaults_and_coercion():
    d = Demo.from_mapping({"theta": 1, "axes": [1, 2, 3]})
    assert d.theta == 1.0 and isinstance(d.theta, float)
    assert d.axes == (1.0, 2.0, 3.0)
    assert Demo.from_mapping(d.to_dict()) == d


@pytest.mark.parametrize("table, match", [
    ({"thta": 1.0}, r"sec\.thta: unknown key; valid keys are: axes, flag, mode, n, name, theta"),
    ({"theta": -1.0}, r"sec\.theta = -1.0: must be > 0.0 and <= 2.0"),
    ({"theta": 3}, r"sec\.theta = 3.0: must be > 0.0 and <= 2.0"),
    ({"theta": "big"}, r"sec\.theta = 'big': must be a number"),
    ({"n": 1.5}, r"sec\.n = 1.5: must be an integer"),
    ({"n": True}, r"sec\.n = True: must be an integer"),
    ({"mode": "c"}, r"sec\.mode = 'c': must be one of \['a', 'b'\]"),
    ({"axes": [1, 2]}, r"sec\.axes = \[1, 2\]: must have 3 entries"),
    ({"axes": [1, -2, 3]}, r"sec\.axes = \(1.0, -2.0, 3.0\): must be > 0.0"),
    ({"flag": 1}, r"sec\.flag = 1: must be true or false"),
    ({"theta": float("nan")}, r"must be finite"),
    ({"mode": "b", "n": 1}, r"sec\.n = 1: must be >= 2 when mode = 'b'"),
])
def test_bad_values(table, match):
    with pytest.raises(InputError, match=match):
        Demo.from_mapping(table, where="sec")


def test_backend_key_is_reserved():
    assert Demo.from_mapping({"backend": "x"}) == Demo()


def test_describe_documents_fields():
    rows = {r["key"]: r for r in Demo.describe()}
    assert rows["theta"]["range"] == "> 0.0 and <= 2.0" and rows["theta"]["doc"] == "opening angle"


@dataclass(frozen=True)
class Physical(Options):
    speed: float = opt(1.0, gt=0.0, unit="m/s")
    length: float = opt(1.0, ge=0.0, unit="m")
    count: int = opt(1, ge=1)


@pytest.mark.parametrize("table, match", [
    ({"count": 2**63}, r"^sec\.count = 9223372036854775808: must be a 64-bit integer \(\|n\| < 2\*\*63\)$"),
    ({"count": -(2**63) - 1}, r"must be a 64-bit integer"),
    ({"speed": 10**400}, r"^sec\.speed = <integer of ~401 digits>: must be a finite number \(\|x\| < 1\.8e308\)$"),
    ({"speed": 3e8}, r"^sec\.speed = 300000000\.0: must be > 0\.0 and below the speed of light c = 299792458 m/s"),
    ({"length": 1e9}, r"^sec\.length = 1000000000\.0: must be >= 0\.0 and 0 or between 1e-6 m and 1e8 m"),
    ({"length": 1e-9}, r"between 1e-6 m and 1e8 m"),
    ({"speed": "v" * 20000}, r"^sec\.speed = 'v+\.\.\.v+': must be a number$"),
    ({"speed": [[[[[1.0]]]]]}, r"^sec\.speed = \[\[\[\.\.\.\]\]\]: must be a number$"),
    ({"k" * 5000: 1}, r"^sec\.'k+\.\.\.k+': unknown key; valid keys are: count, length, speed$"),
])
def test_hostile_values(table, match):
    with pytest.raises(InputError, match=match) as e:
        Physical.from_mapping(table, where="sec")
    assert len(str(e.value)) <= 300


def test_plausible_values_pass():
    p = Physical.from_mapping({"speed": 299792457.0, "length": 0.0, "count": 2**63 - 1})
    assert p.speed == 299792457.0 and p.length == 0.0
    assert Physical.from_mapping({"length": 99_999_999.0}).length == 99_999_999.0


def test_messages_are_capped():
    e = InputError("k = " + "x" * 1000 + ": must be short")
    assert len(str(e)) == 300 and str(e).startswith("k = xxx") and str(e).endswith(": must be short")


def test_prefix_not_doubled():
    from rubblebridge.options import _prefixed

    assert _prefixed("impact: give both lon_deg and lat_deg", "impact", set()) == "impact: give both lon_deg and lat_deg"
    assert _prefixed("edit: give both", "shape.edits[0]", {"radius"}) == "shape.edits[0]: give both"
    assert _prefixed("radius = -1: must be > 0", "shape.edits[0]", {"radius"}) == "shape.edits[0].radius = -1: must be > 0"
    assert _prefixed("impact.speed = 1: x", "impact", {"speed"}) == "impact.speed = 1: x"
