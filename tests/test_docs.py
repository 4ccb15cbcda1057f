"""The documentation against the code: the generated reference is current, every command in
the README and docs/ parses with the real program's parser, the README's results table is
what the newest result files say, links resolve, and nothing points outside the repository.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import importlib.util
import itertools
import json
import re
import shlex
import sys
from pathlib import Path

import pytest

from gcs.core.results import latest, load_results

ROOT = Path(__file__).resolve().parent.parent
README = ROOT / "README.md"
DOCS = ROOT / "docs"
PAGES = [README, *sorted(DOCS.rglob("*.md"))]

# Pages other branches add; a link to one may dangle until they are merged.
PENDING_PAGES: set[str] = set()

# The program a command starts, and the function that parses its flags.
ENTRY_POINTS = {
    "flypend-gcs": "gcs.cli:run",
    "flypend-sim": "vehicle_sim.cli:options_from_args",
    "flypend-eval": "gcs.eval.cli:main",
    "flypend-mocap": "motion_capture.cli:main",
}
SHELL_LANGS = {"sh", "bash", "shell", "console"}


def _load_script(name: str):
    spec = importlib.util.spec_from_file_location(f"docs_{name}", DOCS / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_reference_is_current():
    expected = _load_script("make_reference").render()
    assert (DOCS / "reference.md").read_text(encoding="utf-8") == expected, (
        "docs/reference.md is stale: run python docs/make_reference.py"
    )


def test_readme_is_short():
    assert len(README.read_text(encoding="utf-8").splitlines()) <= 250


def test_nothing_points_outside_the_repository():
    # Built in pieces so that this file does not match itself.
    outside = re.compile(r"\.\./shar" + r"ed|/work/shar" + r"ed|spec" + r"s/")
    found = []
    for top in ("gcs", "vehicle_sim", "motion_capture", "docs", "benchmarks", "tests", ".ci"):
        for path in sorted((ROOT / top).rglob("*")):
            if path.is_file() and path.suffix in {".py", ".md", ".toml", ".txt", ""}:
                text = path.read_text(encoding="utf-8", errors="replace")
                found += [f"{path.relative_to(ROOT)}:{m.group()}" for m in outside.finditer(text)]
    for path in (README, ROOT / "pyproject.toml"):
        found += [f"{path.name}:{m.group()}" for m in outside.finditer(path.read_text())]
    assert found == []


def _links(page: Path) -> list[str]:
    text = re.sub(r"```.*?```", "", page.read_text(encoding="utf-8"), flags=re.S)
    return re.findall(r"\]\(([^)\s]+)\)", text)


def _anchors(page: Path) -> set[str]:
    """GitHub's heading anchors: lower case, punctuation dropped, spaces to dashes."""
    anchors = set()
    for line in page.read_text(encoding="utf-8").splitlines():
        if line.startswith("#"):
            title = line.lstrip("#").strip().lower()
            title = re.sub(r"[^\w\- ]", "", title)
            anchors.add(title.replace(" ", "-"))
    return anchors


@pytest.mark.parametrize("page", PAGES, ids=lambda p: str(p.relative_to(ROOT)))
def test_links_resolve(page):
    broken = []
    for link in _links(page):
        if re.match(r"[a-z]+://", link):
            continue
        target, _, anchor = link.partition("#")
        path = (page.parent / target).resolve() if target else page
        relative = path.relative_to(ROOT).as_posix() if path.is_relative_to(ROOT) else link
        if not path.exists():
            if relative not in PENDING_PAGES:
                broken.append(link)
            continue
        if anchor and path.suffix == ".md" and anchor not in _anchors(path):
            broken.append(link)
    assert broken == [], f"{page.name}: broken links {broken}"


# --- the commands of the README and the guides --------------------------------------------


def _shell_commands(page: Path) -> list[str]:
    """Every command line in the page's sh/bash/console blocks (comments and prompts off)."""
    commands = []
    for lang, body in re.findall(r"```(\w*)\n(.*?)```", page.read_text(encoding="utf-8"), re.S):
        if lang not in SHELL_LANGS:
            continue
        for line in body.replace("\\\n", " ").splitlines():
            line = line.strip()
            if lang == "console" and not line.startswith("$ "):
                continue
            line = line.removeprefix("$ ")
            if not line or line.startswith("#"):
                continue
            for part in re.split(r"&&|;", line):
                part = part.split(" #", 1)[0].strip()
                if part:
                    commands.append(part)
    return commands


def _all_commands() -> list[tuple[str, str]]:
    return [(str(p.relative_to(ROOT)), c) for p in PAGES for c in _shell_commands(p)]


class _Parsed(BaseException):
    """Raised right after a program's parser accepted its arguments: nothing is flown."""


@pytest.fixture
def parse_only(monkeypatch):
    original = argparse.ArgumentParser.parse_args

    def parse_args(self, args=None, namespace=None):
        original(self, args, namespace)
        raise _Parsed

    monkeypatch.setattr(argparse.ArgumentParser, "parse_args", parse_args)


def _entry(spec: str):
    module, _, name = spec.partition(":")
    return getattr(importlib.import_module(module), name)


def _check_command(where: str, command: str) -> None:
    words = shlex.split(command)
    for stop in (">", "2>", "|", "&"):
        if stop in words:
            words = words[: words.index(stop)]
    words = [w for w in words if not re.match(r"^\d?>", w)]
    program, args = words[0], words[1:]
    while program in {"sudo", "nice", "chrt"} or program.startswith("-"):
        words = words[1:]
        program, args = words[0], words[1:]
    if program in ENTRY_POINTS:
        target = _entry(ENTRY_POINTS[program])
    elif program in {"python", "python3"} and args[:1] == ["-m"]:
        module = args[1]
        if importlib.util.find_spec(module) is None:
            pytest.fail(f"{where}: {command!r}: no module {module}")
        package = importlib.util.find_spec(module).submodule_search_locations is not None
        target = importlib.import_module(f"{module}.__main__" if package else module).main
        args = args[2:]
    elif program in {"python", "python3"}:
        assert (ROOT / args[0]).is_file(), f"{where}: {command!r}: no file {args[0]}"
        return
    elif program == "pytest":
        _check_pytest(where, command, args)
        return
    else:  # pip, bash, ruff, rerun, ss, ...: only the repository paths they name are checked
        for word in args:
            if word.startswith((".ci/", "docs/", "tests/")):
                assert (ROOT / word).exists(), f"{where}: {command!r}: no {word}"
        return
    try:
        status = target(args)
    except _Parsed:
        return
    except SystemExit as exc:
        pytest.fail(f"{where}: {command!r} was refused by its parser (exit {exc.code})")
    except Exception as exc:
        pytest.fail(f"{where}: {command!r} was refused by its parser: {exc}")
    if status:
        pytest.fail(f"{where}: {command!r} was refused by its parser (exit {status})")
    pytest.fail(f"{where}: {command!r} returned without parsing its flags")


def _check_pytest(where: str, command: str, args: list[str]) -> None:
    text = (ROOT / "pyproject.toml").read_text(encoding="utf-8")
    markers = set(re.findall(r'"(\w+):', text.split("markers", 1)[1].split("]", 1)[0]))
    for flag, value in itertools.pairwise(args):
        if flag == "-m":
            names = set(re.findall(r"\w+", value)) - {"not", "and", "or"}
            assert names <= markers, f"{where}: {command!r}: unknown markers {names - markers}"
    for word in args:
        if word.startswith("tests/"):
            paths = sorted(ROOT.glob(word.split("::")[0]))
            assert paths, f"{where}: {command!r}: no {word}"


@pytest.mark.parametrize(("where", "command"), _all_commands())
def test_documented_command_parses(where, command, parse_only):
    _check_command(where, command)


def test_readme_has_the_quickstart_commands():
    commands = _shell_commands(README)
    assert 'pip install -e ".[test]"' in commands
    assert "pytest" in commands
    assert 'pytest -n 2 -m "not realtime and not firmware"' in commands


def test_a_wrong_flag_in_a_command_is_caught(parse_only):
    with pytest.raises(pytest.fail.Exception, match="refused"):
        _check_command("here", "flypend-eval hover --controler both")
    with pytest.raises(pytest.fail.Exception, match="refused"):
        _check_command("here", "flypend-sim --autopilot apm")


# --- the README's results table against the result files -----------------------------------


def _results_rows(page: Path) -> list[tuple[str, str, str, str]]:
    """(scenario, metric key, ADRC cell, LQR cell) of a page's scenario-and-metric tables.

    The columns are found by their headings, so a table may gain columns (another
    controller, real firmware) without this test reading the wrong ones.
    """
    rows, columns = [], None
    for line in page.read_text(encoding="utf-8").splitlines():
        cells = (
            [c.strip() for c in line.strip().strip("|").split("|")] if line.startswith("|") else []
        )
        if cells and cells[0] == "scenario and metric":
            columns = (cells.index("cascade ADRC"), cells.index("LQR baseline"))
            continue
        m = re.match(r"`([\w-]+)` `(\w+)`", cells[0]) if cells and columns else None
        if m:
            rows.append((m[1], m[2], *(cells[i].strip(" *") for i in columns)))
        elif not cells:
            columns = None
    return rows


def _section(page: Path, heading: str) -> str:
    return page.read_text(encoding="utf-8").split(f"\n## {heading}\n", 1)[1].split("\n## ", 1)[0]


def _eval_commands(text: str) -> list[str]:
    blocks = re.findall(r"```sh\n(.*?)```", text, re.S)
    lines = [line.strip() for block in blocks for line in block.splitlines()]
    return [c for c in lines if c.startswith("flypend-eval ") and " sweep " not in f"{c} "]


def _close(value: float, cell: str) -> bool:
    """`value` shown with the cell's decimals is the cell (thousands commas allowed)."""
    cell = cell.replace(",", "")
    return round(value, len(cell.partition(".")[2])) == float(cell)


@pytest.mark.parametrize(
    ("page", "heading"), [(README, "Results"), (DOCS / "evaluator.md", "Result files")]
)
def test_quoted_results_are_the_newest_result_files(page, heading):
    runs: dict[tuple[str, str], dict] = {}
    for command in _eval_commands(_section(page, heading)):
        doc = latest(DOCS / "results", "eval", command)
        assert doc is not None, f"no result file of {command!r} in docs/results"
        for row in doc["result"]["runs"]:
            # a later command only adds keys: a bisection's other metrics are of its last probe
            known = runs.setdefault((row["scenario"], row["controller"]), {})
            known.update({k: v for k, v in row.items() if k not in known})
    rows = _results_rows(page)
    assert len(rows) >= 3
    for scenario, key, *cells in rows:
        for controller, cell in zip(("adrc", "lqr"), cells, strict=True):
            if not cell:
                continue
            row = runs[(scenario, controller)]
            if cell == "falls":
                assert row["balanced"] is False, (scenario, controller)
                continue
            value = row.get(key)
            assert value is not None, (scenario, key, controller)
            assert _close(value, cell), (scenario, key, controller, value, cell)


def _lookup(document, path: str):
    """Walk `a.b[k=v,k2=v2].c` into a JSON document (a list is searched by its items' keys)."""
    for part in re.findall(r"[^.\[]+(?:\[[^\]]*\])?", path):
        name, _, selector = part.partition("[")
        if name:
            document = document[name]
        if selector:
            wanted = dict(pair.split("=") for pair in selector.rstrip("]").split(","))
            (document,) = [
                item for item in document if all(str(item.get(k)) == v for k, v in wanted.items())
            ]
    return document


def _sourced_figures() -> list[tuple[str, str, str, str]]:
    """(page, kind, path, value cell) of every table row citing `KIND:PATH` as its source."""
    found = []
    for page in PAGES:
        for line in page.read_text(encoding="utf-8").splitlines():
            m = re.match(r"\|[^|]*\| `([\w-]+):([^`]+)` \| ([^|]+) \|", line)
            if m:
                found.append((page.name, m[1], m[2], m[3].strip()))
    return found


def test_sourced_figures_are_the_newest_result_files():
    figures = _sourced_figures()
    assert len(figures) >= 10
    for page, kind, path, cell in figures:
        # the newest file that has the figure (`python -m benchmarks NAME` runs one benchmark)
        values = []
        for doc in load_results(DOCS / "results", kind):
            result = doc["result"].get("benchmarks", doc["result"])
            with contextlib.suppress(KeyError, TypeError, ValueError):
                values.append(_lookup(result, path))
        assert values, f"{page}: no docs/results/{kind}-*.json has {path}"
        assert _close(values[-1], cell), (page, kind, path, values[-1], cell)


VEHICLE_COLUMNS = {
    "bundled model": "model",
    "ArduCopter in the loop": "ardupilot",
    "PX4 in the loop": "px4",
}


def _vehicle_rows(page: Path) -> list[tuple[str, str, str, str]]:
    """(vehicle, mission, metric key, cell) of a page's three-vehicle tables."""
    rows, columns = [], None
    for line in page.read_text(encoding="utf-8").splitlines():
        cells = (
            [c.strip() for c in line.strip().strip("|").split("|")] if line.startswith("|") else []
        )
        if cells and cells[0] == "mission and metric":
            columns = {i: VEHICLE_COLUMNS[c] for i, c in enumerate(cells) if c in VEHICLE_COLUMNS}
            continue
        m = re.match(r"`([\w-]+)` `(\w+)`", cells[0]) if cells and columns else None
        if m:
            rows.extend((vehicle, m[1], m[2], cells[i]) for i, vehicle in columns.items())
        elif not cells:
            columns = None
    return rows


def test_the_three_vehicle_table_is_the_newest_result_file():
    doc = latest(DOCS / "results", "vehicles")
    assert doc is not None, "no docs/results/vehicles-*.json"
    rows = _vehicle_rows(README)
    assert len(rows) >= 9
    for vehicle, mission, key, cell in rows:
        flight = doc["result"]["vehicles"][vehicle][mission]
        if cell == "falls":
            assert flight["balanced"] is False, (vehicle, mission)
        elif cell == "never":
            assert flight[key] is None, (vehicle, mission, key)
        else:
            assert _close(flight[key], cell), (vehicle, mission, key, flight[key], cell)


def test_a_figure_that_does_not_match_its_file_is_caught():
    assert _close(22.65012, "22.7") and not _close(22.65012, "22.6")
    assert _close(236958.1, "236,958")
    doc = {"limits": [{"case": "adrc", "scenario": "hover", "x": 1}, {"case": "lqr", "x": 2}]}
    assert _lookup(doc, "limits[case=adrc,scenario=hover].x") == 1
    assert _lookup(doc, "limits[case=lqr].x") == 2


def test_results_files_name_their_command():
    for path in sorted((DOCS / "results").glob("*.json")):
        doc = json.loads(path.read_text(encoding="utf-8"))
        assert doc["command"] and doc["measured_utc"] and "result" in doc, path.name
        assert path.name.startswith(doc["kind"] + "-"), path.name


if __name__ == "__main__":  # pragma: no cover
    sys.exit(pytest.main([__file__, "-q"]))
