"""The README's topic table is the one `trundle topics` prints, so the docs cannot drift from the code."""

from pathlib import Path

from trundle.topics import markdown_table


def test_readme_topic_table_is_current():
    text = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    start = text.index("<!-- topics:begin")
    block = text[text.index("\n", start) + 1: text.index("<!-- topics:end -->")].strip()
    assert block == markdown_table("robot")


def test_readme_opens_with_the_two_commands():
    text = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    head = text[:400]
    assert "make run" in head and "make test" in head
