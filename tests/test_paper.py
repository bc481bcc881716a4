"""The paper and the technical report beside it: their tables are the committed benchmark output,
not typed by hand; the paper is a JOSS paper in length, date and citations."""

import calendar
import importlib.util
import json
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).parent.parent
PAPER = ROOT / "paper" / "paper.md"
REPORT = ROOT / "paper" / "report.md"
BIB = ROOT / "paper" / "paper.bib"
RESULTS = ROOT / "benchmarks" / "results" / "full"
TABLES = RESULTS / "tables"
DOCUMENTS = (PAPER, REPORT)

_FIGURE = re.compile(r"!\[.*?\]\((?P<path>[^)\s]+)\)", re.S)


def _run_module():
    spec = importlib.util.spec_from_file_location("benchmarks_run", ROOT / "benchmarks" / "run.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _split_front_matter(text: str) -> tuple[str, str]:
    match = re.match(r"---\n(.*?)\n---\n", text, re.S)
    assert match, "no YAML front matter"
    return match[1], text[match.end() :]


def _front_matter_field(text: str, key: str) -> str:
    front, _ = _split_front_matter(text)
    match = re.search(rf"^{key}:\s*(.+)$", front, re.M)
    assert match, f"front matter has no {key}"
    return match[1].strip().strip("'\"")


def _body(text: str) -> str:
    """The prose a JOSS word count reads: no front matter, no references, code or figures."""
    _, body = _split_front_matter(text)
    body = re.split(r"^# References\b", body, flags=re.M)[0]
    body = re.sub(r"^```.*?^```", " ", body, flags=re.S | re.M)
    body = _FIGURE.sub(" ", body)
    return re.sub(r"<!--.*?-->", " ", body, flags=re.S)


def _words(text: str) -> int:
    return len(re.findall(r"\S*\w\S*", _body(text)))


def _without_code(text: str) -> str:
    text = re.sub(r"^```.*?^```", " ", text, flags=re.S | re.M)
    return re.sub(r"`[^`\n]*`", " ", text)


def _citations(text: str) -> set[str]:
    """Keys cited as ``[@key]``, ``[@a; @b]`` or in narrative form ``@key``."""
    _, body = _split_front_matter(text)
    return set(re.findall(r"(?<![\w@.])@([A-Za-z](?:[\w:-]*\w)?)", _without_code(body)))


def _bib_keys() -> set[str]:
    return set(re.findall(r"^@\w+\{([^,\s]+),", BIB.read_text(), re.M))


@pytest.mark.skipif(not TABLES.is_dir(), reason="no committed full benchmark results")
def test_report_tables_match_committed_results():
    run = _run_module()
    blocks = run.paper_blocks(REPORT.read_text())
    assert blocks, "report.md has no generated tables"
    missing = sorted(path.stem for path in TABLES.glob("*.md") if path.stem not in blocks)
    assert not missing, f"report.md lacks the tables {missing}"
    for document in DOCUMENTS:
        for name, body in run.paper_blocks(document.read_text()).items():
            assert body == (TABLES / f"{name}.md").read_text(), f"{document.name}: table {name} differs"


IDENTIFY_TABLES = ROOT / "benchmarks" / "results" / "identify" / "quick" / "tables"


@pytest.mark.skipif(not IDENTIFY_TABLES.is_dir(), reason="no committed identification results")
def test_identification_tables_match_committed_results():
    run = _run_module()
    blocks = run.identify_blocks(REPORT.read_text())
    assert {"identify_accuracy", "identify_heights", "identify_cost"} <= set(blocks)
    for name, body in blocks.items():
        assert body == (IDENTIFY_TABLES / f"{name}.md").read_text(), f"identification table {name} differs"


SUITE_RESULTS = ROOT / "benchmarks" / "results"


@pytest.mark.parametrize(
    ("suite", "modes"), [("consistent", {"quick", "quick-float64", "full"}), ("jumps", {"quick", "full"})]
)
def test_suite_tables_match_committed_results(suite, modes):
    """The tables of the consistency and depth-jump suites in the report are their committed results."""
    blocks = _run_module().suite_blocks(REPORT.read_text(), suite)
    assert modes <= set(blocks)
    for name, body in blocks.items():
        assert body == (SUITE_RESULTS / suite / name / f"{suite}.md").read_text(), f"{suite} table {name} differs"


def test_run_fills_both_documents():
    assert set(_run_module().PAPER_DOCUMENTS) == {PAPER, REPORT}


def test_figures_exist():
    referenced = {}
    for document in DOCUMENTS:
        paths = _FIGURE.findall(document.read_text())
        referenced[document.name] = paths
        for path in paths:
            assert (document.parent / path).is_file(), f"{document.name} includes {path}, not on disk"
    assert 1 <= len(referenced["paper.md"]) <= 2, "the paper has one or two figures"
    included = {Path(path).name for paths in referenced.values() for path in paths}
    for name in _run_module().PAPER_FIGURE_NAMES:
        assert name in included, f"{name} is copied for the paper but included nowhere"


def test_paper_word_count():
    words = _words(PAPER.read_text())
    assert 250 <= words <= 1000, f"paper.md has {words} words; JOSS asks for 250-1000"


def test_word_count_reads_prose_only():
    text = (
        "---\ntitle: x\n---\n\none two\n\n![a caption\nof words](figures/f.png)\n\n"
        "```\ncode\n```\n\n<!-- a note -->\n\n# References\nthree"
    )
    assert _words(text) == 2


@pytest.mark.skipif(not (RESULTS / "meta.json").is_file(), reason="no committed full benchmark results")
def test_paper_date_is_the_results_date():
    stamp = json.loads((RESULTS / "meta.json").read_text())["date"]
    year, month, day = (int(part) for part in stamp[:10].split("-"))
    expected = f"{day} {calendar.month_name[month]} {year}"  # "15 December 2026"
    for document in DOCUMENTS:
        assert _front_matter_field(document.read_text(), "date") == expected, document.name
    assert _front_matter_field(PAPER.read_text(), "bibliography") == "paper.bib"


def test_citations_are_in_the_bibliography():
    keys = _bib_keys()
    assert _citations("---\nx: 1\n---\nsee @queau2018 and [@a; @b2], not `x@y` or me@example.org") == {
        "queau2018",
        "a",
        "b2",
    }
    for document in DOCUMENTS:
        cited = _citations(document.read_text())
        assert cited, f"{document.name} cites nothing"
        unknown = sorted(cited - keys)
        assert not unknown, f"{document.name} cites {unknown}, not in paper.bib"


@pytest.mark.skipif(not TABLES.is_dir(), reason="no committed full benchmark results")
def test_paper_numbers_come_from_the_results():
    """Every decimal the paper quotes stands in a committed table, and every table it cites is
    one of the report's."""
    tables = "\n".join(path.read_text() for path in sorted(TABLES.glob("*.md")))
    body = _body(PAPER.read_text())
    numbers = re.findall(r"(?<![\w.])\d+\.\d+(?:e[-+]?\d+)?(?![\w.]*\w)", body)
    assert numbers, "the paper quotes no result"
    for number in numbers:
        assert re.search(rf"(?<![\d.]){re.escape(number)}(?!\d)", tables), f"{number} is in no table"
    report = REPORT.read_text()
    cited = re.findall(r"Tables? (\d+)(?: and (\d+))?", body)
    assert cited, "the paper cites no table of the report"
    for number in {n for pair in cited for n in pair if n}:
        assert f"**Table {number}.**" in report, f"the report has no Table {number}"
