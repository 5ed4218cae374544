"""The project speaks of the product: no text about how it was made.

README, docs, code, docstrings, data files shipped with the code and the command line's help never mention
rounds of work, sessions, who did what, the project's own issue numbers or its branches. Upstream issues stay
when they name their project ("PythonFMU #228", "FMPy issue 409"). History belongs in CHANGELOG.md (by date and
commit), timings in docs/measurements.md, judged samples in docs/validation.md; those records may cite commits,
but not issues or sessions either.
"""
from __future__ import annotations

import re
from pathlib import Path

import pytest

from orchestration.cli import _parser

ROOT = Path(__file__).resolve().parents[1]

UPSTREAM = ("PythonFMU", "pythonfmu", "FMPy", "fmpy", "libcosim", "libcosimpy", "python-control", "scipy", "SciPy",
            "numpy", "NumPy", "Dask", "dask", "distributed", "mypy", "mypyc", "Ecos", "ecospy", "CPython", "cpython",
            "setuptools", "pip", "pandas", "matplotlib", "glibc", "OSP", "Modelica", "FMI", "CoFmuPy")
"""Projects whose issue numbers a text may cite (when the name comes right before the number)."""

_UPSTREAM_BEFORE = re.compile(r"(?:" + "|".join(re.escape(n) for n in UPSTREAM) + r")['’]?s?[\s(]*$")

PATTERNS = {
    "an issue number": re.compile(r"\b(?:[Ii]ssues?|PRs?|[Pp]ull [Rr]equests?|[Tt]ickets?)(?:\s+#?|\s*#)\d+"),
    "the issue itself": re.compile(r"\b(?:the issue(?:['’]s)?|issue['’]s|(?:before|after|since) issue)\b", re.I),
    "an issue's acceptance text": re.compile(r"\bdone when\b", re.I),
    "a session": re.compile(r"\bsessions?\s+\d+|\b(?:this|that|the|a|each|every|one|previous|earlier|later|last|"
                            r"next)\s+session(?:['’]s)?\b(?!\s+fixture)", re.I),
    "a round of work": re.compile(r"\brounds?\s+of\s+work\b|\bround\s+\d+\b|\b(?:this|previous|earlier|later|last|"
                                  r"next)\s+round\b", re.I),
    "who did what": re.compile(r"\bthe lead\b|\b(?:sub-?)?agents?\b|\bhelper (?:sessions?|agents?)\b|"
                               r"\b(?:another|other) developers?\b|\bthe brief\b", re.I),
    "a branch": re.compile(r"\b(?:on|against|before|since|than) main\b(?!\s*\()", re.I),
}
"""What development talk looks like, by what it is."""

TEXT_FILES = ("README.md", "CHANGELOG.md", "pyproject.toml", ".ci/run")
TREES = {"docs": ("*.md",), "ssmr_cosim": ("*.py",), "orchestration": ("*.py", "*.toml", "*.md"),
         "components": ("*.py", "*.c", "*.h", "*.md"), "tests": ("*.py", "*.md", "*.toml"),
         "results/reference": ("*.md",)}
"""Where the product's text is: the manual, the records, the code and what ships with it."""


def product_files() -> list[Path]:
    files = [ROOT / f for f in TEXT_FILES if (ROOT / f).is_file()]
    for folder, patterns in TREES.items():
        for pattern in patterns:
            files += [p for p in (ROOT / folder).rglob(pattern)
                      if not any(part in ("build", "__pycache__") or part.endswith(".egg-info")
                                 for part in p.relative_to(ROOT).parts)]
    return sorted(set(files) - {Path(__file__).resolve()})


def development_talk(text: str) -> list[str]:
    """Each place in `text` that speaks of how the project was made: ``line N: what (the words)``."""
    found = []
    for what, pattern in PATTERNS.items():
        for m in pattern.finditer(text):
            if what == "an issue number" and _UPSTREAM_BEFORE.search(text[max(0, m.start() - 40):m.start()]):
                continue
            if what == "the issue itself" and _UPSTREAM_BEFORE.search(text[max(0, m.start() - 40):m.start()]):
                continue
            line = text.count("\n", 0, m.start()) + 1
            found.append(f"line {line}: {what} ({m.group(0)!r})")
    return found


@pytest.mark.parametrize("kind, text, flagged", [
    ("internal", "the five rates of issue 20 beside 1 kHz", True),
    ("internal", "(issue 12: 0)", True),
    ("internal", "measured in session 13 on a noisy day", True),
    ("internal", "above the issue's 1x", True),
    ("internal", "the rules on main", True),
    ("internal", "the round of work that took it", True),
    ("upstream", "no dlclose of a pythonfmu library (PythonFMU #228)", False),
    ("upstream", "fmpy's container FMU has no multi-rate stepping (FMPy issue 409)", False),
    ("upstream", "(PythonFMU issue #202; pythonfmu's README", False),
    ("product", "@pytest.fixture(scope=\"session\")", False),
    ("product", "built once per session from the current sources", False),
    ("product", "the session fixture `ssmr_fmu_dir`", False),
    ("product", "the counters pr1, pr2 of the SSP", False),
    ("product", "[[runs]] #2: unknown axis 'motor'", False),
    ("product", "keeps (105) to round-off", False),
    ("product", "if __name__ == \"__main__\": main()", False),
])
def test_the_patterns_tell_development_talk_from_the_product(kind, text, flagged):
    assert bool(development_talk(text)) == flagged, (kind, text, development_talk(text))


@pytest.mark.parametrize("path", product_files(), ids=lambda p: str(p.relative_to(ROOT)))
def test_no_development_talk_in(path):
    found = development_talk(path.read_text(encoding="utf-8", errors="replace"))
    assert not found, f"{path.relative_to(ROOT)}: " + "; ".join(found[:12]) + (
        f" (+{len(found) - 12} more)" if len(found) > 12 else "")


def _help_texts() -> dict[str, str]:
    parser = _parser()
    texts = {"ssmr-cosim": parser.format_help()}
    sub = next(a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction")
    texts.update({f"ssmr-cosim {name}": p.format_help() for name, p in sub.choices.items()})
    return texts


def test_no_development_talk_in_the_command_line_help():
    found = {cmd: development_talk(text) for cmd, text in _help_texts().items()}
    assert not any(found.values()), {cmd: f for cmd, f in found.items() if f}
