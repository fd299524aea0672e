"""Generate the run-file reference from the options dataclasses (single source of truth).

``python -m rubblebridge.runfile.docs`` prints Markdown; ``--update docs/runfile.md`` rewrites
the block between the ``<!-- runfile-reference -->`` markers.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from .. import runfile

BEGIN, END = "<!-- runfile-reference:begin -->", "<!-- runfile-reference:end -->"


def _table(cls) -> list[str]:
    rows = ["| key | type | default | unit | allowed | meaning |", "|---|---|---|---|---|---|"]
    for r in cls.describe():
        allowed = r["range"] or (", ".join(map(str, r["choices"])) if r["choices"] else "")
        default = "—" if r["default"] is None else f"`{r['default']!r}`"
        typ = str(r["type"]).replace("typing.", "").replace("|", "\\|")
        rows.append(f"| `{r['key']}` | {typ} | {default} | {r['unit']} | {allowed} | {r['doc']} |")
    return rows


def reference() -> str:
    from ..model import MATERIALS
    from ..plugins import get_registry

    out = ["Top level: `seed` (integer >= 0, default 0), `name` (default: the file's stem), `description`.", ""]
    for section in runfile.SECTION_OPTIONS:
        try:
            cls = runfile._load_options_class(section)
        except Exception as e:  # pragma: no cover
            out += [f"## `[{section}]`", "", f"(unavailable: {e})", ""]
            continue
        out += [f"## `[{section}]`", "", (cls.__doc__ or "").strip().split("\n")[0], "", *_table(cls), ""]
    reg = get_registry()
    for section, role in runfile.BACKEND_SECTIONS.items():
        extra = ' (`backend = "none"`: no self-gravity)' if section == "gravity" else ""
        default = [i.name for i in reg.defaults(role)]  # highest default_priority first
        if len(default) == 1:
            dflt = f'`backend = "{default[0]}"` by default'
        elif default:
            dflt = "by default `backend = " + '`, else `'.join(f'"{d}"' for d in default) + "` (the first available)"
        else:
            dflt = "no default (name one)"
        out += [f"## `[{section}]` — {role} backends, {dflt}{extra}", ""]
        for info in reg.infos(role):
            doc = (info.cls.__doc__ or "").strip().split("\n")[0]
            out += [f"### `backend = \"{info.name}\"`", "", doc, "", *_table(info.cls.Options), ""]
    out += ["## `[material]`", "",
            "`name` picks a shipped material: `olivine` (the default: MODEL.md §7's olivine table with "
            "Grady-Kipp flaw damage, `tensile_failure = \"grady-kipp\"`, Benz & Asphaug 1999 basalt Weibull "
            "parameters) or `olivine-thesis` (the thesis's model as written, `tensile_failure = \"none\"`); "
            "any field below overrides it (SI units). `tensile_failure`: `none`, `pmin` (D = 1 once "
            "p < -tensile_strength), `principal` (D = 1 once the largest principal stress exceeds "
            "tensile_strength), `grady-kipp` (`weibull_k` flaws per m^3, `weibull_m`, crack growth "
            "`crack_speed` c_L, seeds `flaw_seed`); see `rubblebridge.physics.fracture`.", "",
            "| key | default (`olivine`) |", "|---|---|"]
    out += [f"| `{k}` | `{v!r}` |" for k, v in MATERIALS["olivine"].to_dict().items() if k != "name"]
    out += ["", "## `[output]`", "", *_table(runfile.OutputOptions), ""]
    out += _study_reference()
    return "\n".join(out)


def _study_reference() -> list[str]:
    """``[study]`` (and ``[campaign]``, a study with one series) of a study file."""
    from ..pipeline.campaign import CampaignOptions
    from ..pipeline.study import JobqueueOptions, StudyOptions

    return ["## `[study]` (study files: `rubblebridge study FILE`)", "",
            "The members are the product of the axes `sets` (`[study.sets.NAME]`: dotted run-file overrides), "
            "`matrix` (`[study.matrix]`: dotted key = list of values), `scatter` (a list of tables of impact "
            "keys), `series` (`[study.series]`: `vary`, `values`) and `seeds`; see docs/studies.md.", "",
            *_table(StudyOptions), "", "### `[study.jobqueue]`", "", (JobqueueOptions.__doc__ or "").strip(), "",
            *_table(JobqueueOptions), "", "## `[campaign]` (a study with one series: `rubblebridge campaign FILE`)",
            "", *_table(CampaignOptions), ""]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m rubblebridge.runfile.docs")
    ap.add_argument("--update", metavar="FILE", help="rewrite the reference block in this file")
    args = ap.parse_args(argv)
    text = reference()
    if not args.update:
        print(text)
        return 0
    p = Path(args.update)
    doc = p.read_text()
    i, j = doc.index(BEGIN), doc.index(END)
    p.write_text(doc[: i + len(BEGIN)] + "\n" + text + "\n" + doc[j:])
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
