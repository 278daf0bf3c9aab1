"""The runtime (``pipeline``) reads the bank only through :class:`membank.bank.Bank` (``select``,
``embeddings``, ``state_key``): no string literal in its modules holds SQL against the bank's views (``bank``,
``triplets``, ``bank_all``, ``embeddings_<model>``), names a view for SQL built elsewhere
(``BANK_VIEW = "bank"``, ``view="triplets"``) or builds a view's name; that SQL lives in
:mod:`membank.bank_reads`.

String constants are found with :mod:`ast` (the literal parts of f-strings included); docstrings are prose and
are not looked at.
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

# A view read in SQL (any case, the name bare or quoted), the bank_all view named anywhere, or a string that is
# the start of an embeddings view's name ("embeddings_" + model).
_VIEW_SQL = re.compile(r"""\b(?:FROM|JOIN)\s+["']?(?:bank|triplets|bank_all|embeddings_\w*)\b""", re.IGNORECASE)
_BANK_ALL = re.compile(r"\bbank_all\b", re.IGNORECASE)
_VIEW_NAME = re.compile(r"^embeddings_\w*$")


def is_bank_sql(text: str) -> bool:
    return bool(_VIEW_SQL.search(text) or _BANK_ALL.search(text) or _VIEW_NAME.match(text))


def _docstrings(tree: ast.AST) -> set[int]:
    ids = set()
    for node in ast.walk(tree):
        if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)) and node.body:
            first = node.body[0]
            if isinstance(first, ast.Expr) and isinstance(first.value, ast.Constant):
                ids.add(id(first.value))
    return ids


VIEWS = ("bank", "triplets", "bank_all")


def _view_names(tree: ast.AST) -> set[int]:
    """The string constants that name a view for SQL built elsewhere: ``BANK_VIEW = "bank"``, ``view="bank"``."""
    ids = set()
    for node in ast.walk(tree):
        if isinstance(node, (ast.Assign, ast.AnnAssign)):
            targets = node.targets if isinstance(node, ast.Assign) else [node.target]
            pairs = [(t.id if isinstance(t, ast.Name) else getattr(t, "attr", ""), node.value) for t in targets]
        elif isinstance(node, ast.keyword):
            pairs = [(node.arg or "", node.value)]
        elif isinstance(node, ast.arguments):  # def f(view="bank")
            args = [*node.posonlyargs, *node.args]
            pairs = list(zip([a.arg for a in args[len(args) - len(node.defaults) :]], node.defaults, strict=True))
            pairs += [(a.arg, d) for a, d in zip(node.kwonlyargs, node.kw_defaults, strict=True) if d is not None]
        else:
            continue
        for name, value in pairs:
            if "view" in name.lower() and isinstance(value, ast.Constant) and value.value in VIEWS:
                ids.add(id(value))
    return ids


def bank_sql_in(source: str, filename: str) -> list[str]:
    """``filename:line: text`` for every string constant of ``source`` that holds SQL against a bank view or
    names a view for SQL."""
    tree = ast.parse(source, filename)
    skip, names = _docstrings(tree), _view_names(tree)
    return [
        f"{filename}:{node.lineno}: {node.value.strip()[:100]!r}"
        for node in ast.walk(tree)
        if isinstance(node, ast.Constant) and isinstance(node.value, str) and id(node) not in skip
        and (is_bank_sql(node.value) or id(node) in names)
    ]


def test_the_pipeline_holds_no_sql_against_bank_views():
    paths = sorted((ROOT / "pipeline").rglob("*.py"))
    assert len(paths) > 20
    found = [hit for p in paths for hit in bank_sql_in(p.read_text(), str(p.relative_to(ROOT)))]
    assert not found, ("SQL against the bank's views in pipeline/ (read through membank.bank.Bank: select, "
                       "embeddings, state_key):\n" + "\n".join(found))


def test_the_check_finds_sql_in_strings_and_f_strings():
    source = '''"""Reads FROM bank in prose: a docstring."""
A = "select x from bank where y"
B = f'SELECT * FROM "{v}" JOIN "triplets" USING (triplet_id)'
C = f"SELECT vector FROM embeddings_{m}"
D = "embeddings_" + model
E = "the bank view"
F = "Folder under BANK/embeddings/ and DuckDB view embeddings_<name>"
G = "SELECT * FROM bank_all"
BANK_VIEW = "bank"
t = read(bank, view="triplets")
label = "bank"


def q(bank, view="bank", *, other_view="triplets"):
    pass


def f():
    """FROM bank, again prose."""
'''
    lines = [int(hit.split(":")[1]) for hit in bank_sql_in(source, "sample.py")]
    assert sorted(lines) == [2, 3, 4, 5, 8, 9, 10, 14, 14]
