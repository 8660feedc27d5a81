"""report.html is the report's Markdown rendered by a CommonMark renderer: lists are lists, tables are
tables, and the page is self-contained (every figure inlined)."""
import base64
from html.parser import HTMLParser

from mixerlab.report.reproduction import markdown_page

PNG = base64.b64decode("iVBORw0KGgoAAAANSUhEUgAAAAEAAAABCAYAAAAfFcSJAAAADUlEQVR42mP8z8BQDwAEhQGAhKmMIQAAAABJRU5ErkJggg==")

REPORT = """# A title

Mixer: shell 40 mm across (r < R/2 & more).

**INCOMPLETE: the run stopped at t = 3.950 s**: every value below is at the end of what was run.

| measure | quadrants | annuli |
|---|---|---|
| % mixed after 13 rev | 61.2 | - |

- settled bed: 8.0 mm deep
- core (r < R/2) angular velocity: 3.00 rad/s

![Figure 4](fig4.png)
"""


class _Tree(HTMLParser):
    """Each start tag with the tags open around it, and every img's src."""

    VOID = {"img", "meta", "br", "hr"}

    def __init__(self):
        super().__init__()
        self.stack, self.seen, self.srcs = [], [], []

    def handle_starttag(self, tag, attrs):
        self.seen.append((tag, tuple(self.stack), dict(attrs)))
        if tag == "img":
            self.srcs.append(dict(attrs)["src"])
        if tag not in self.VOID:
            self.stack.append(tag)

    def handle_startendtag(self, tag, attrs):  # <img ... />
        self.handle_starttag(tag, attrs)

    def handle_endtag(self, tag):
        assert self.stack and self.stack[-1] == tag, (tag, self.stack)
        self.stack.pop()


def _parse(page: str) -> _Tree:
    tree = _Tree()
    tree.feed(page)
    tree.close()
    assert tree.stack == [], tree.stack  # every element closed
    return tree


def test_lists_tables_and_figures_render_as_html(tmp_path):
    (tmp_path / "fig4.png").write_bytes(PNG)
    page = markdown_page(REPORT, tmp_path, "A <title>")
    tree = _parse(page)
    items = [outer for tag, outer, _ in tree.seen if tag == "li"]
    assert len(items) == 2 and all(outer[-1] == "ul" for outer in items)  # no <li> outside a list
    assert [outer[-1] for tag, outer, _ in tree.seen if tag == "table"] == ["body"]
    assert [outer[-2:] for tag, outer, _ in tree.seen if tag == "th"] == [("thead", "tr")] * 3
    assert [outer[-2:] for tag, outer, _ in tree.seen if tag == "td"] == [("tbody", "tr")] * 3
    assert "<th>measure</th>" in page and "<td>61.2</td>" in page
    assert tree.srcs == ["data:image/png;base64," + base64.b64encode(PNG).decode()]  # self-contained
    assert "<title>A &lt;title&gt;</title>" in page and "r &lt; R/2 &amp; more" in page
    warning = [attrs for tag, _, attrs in tree.seen if tag == "p" and attrs.get("class") == "warning"]
    assert len(warning) == 1 and "<strong>INCOMPLETE: the run stopped at t = 3.950 s</strong>" in page
    assert "<h1>A title</h1>" in page


def test_raw_html_in_the_markdown_is_escaped(tmp_path):
    page = markdown_page("a run named <script>alert(1)</script>\n", tmp_path, "t")
    assert "<script>" not in page and "&lt;script&gt;" in page
