"""runtime.codegen: the literal block of runtime/wirekernel.py is the one the declarations write."""

from __future__ import annotations

import ast
import dataclasses
from pathlib import Path

import pytest

from interfaces import layouts
from runtime import codegen


def test_wirekernel_literals_are_current() -> None:
    text = codegen.WIREKERNEL.read_text()
    assert codegen.literal_block(text) == codegen.wirekernel_literals(), (
        "run `python -m runtime.codegen`"
    )


def test_a_changed_declaration_changes_the_block(monkeypatch: pytest.MonkeyPatch) -> None:
    before = codegen.wirekernel_literals()
    odometry = layouts.ODOMETRY
    longer = (odometry.default_strings[0], b"another_child_frame\0")
    monkeypatch.setattr(layouts, "ODOMETRY", dataclasses.replace(odometry, default_strings=longer))
    after = codegen.wirekernel_literals()
    assert after != before and f"ODOMETRY_SIZE = {odometry.size(longer)}" in after


def test_main_rewrites_only_the_block(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    block = codegen.wirekernel_literals()
    stale = block.replace("_BLOB_AT = ", "_BLOB_AT = 1 + ")
    target = tmp_path / "wirekernel.py"
    target.write_text(f"head\n{stale}tail\n")
    monkeypatch.setattr(codegen, "WIREKERNEL", target)
    assert codegen.main() == 0
    assert target.read_text() == f"head\n{block}tail\n"
    target.write_text("no block\n")
    assert codegen.main() == 1 and target.read_text() == "no block\n"


def test_the_bytes_literal_reads_back_and_is_double_quoted() -> None:
    raw = bytes(range(256))
    text = codegen._bytes_literal(raw)
    assert text.startswith('b"') and ast.literal_eval(text) == raw
