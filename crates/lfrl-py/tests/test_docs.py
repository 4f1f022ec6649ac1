"""Every ```python block of docs/python.md runs as printed."""

import re

import pytest

from conftest import REPO

BLOCKS = re.findall(r"```python\n(.*?)```", (REPO / "docs" / "python.md").read_text(), re.S)


def test_the_page_has_snippets():
    assert len(BLOCKS) >= 2


@pytest.mark.parametrize("index", range(len(BLOCKS)))
def test_snippet_runs(index):
    exec(compile(BLOCKS[index], f"docs/python.md block {index}", "exec"), {"__name__": "__doc_snippet__"})
