"""MkDocs hook: pages that need no file of their own.

* Every nav entry ``api/<module>.md`` without a file in docs/api/ becomes the page
  ``::: nanosat_jax.<module>`` (mkdocstrings), so documenting a new module is one nav line.
* The notebooks live in notebooks/ at the repository root (where the tests run them); their nav
  entries ``notebooks/<name>.ipynb`` are served from there, outputs as stored (no execution).
* The docstrings start lists right after a line of text, as plain text reads best; Markdown needs
  a blank line there, which `ListsAfterText` inserts (pages and docstrings alike).
"""

import re
from pathlib import Path

from markdown.extensions import Extension
from markdown.preprocessors import Preprocessor
from mkdocs.plugins import event_priority
from mkdocs.structure.files import File

PACKAGE = "nanosat_jax"
_ITEM = re.compile(r"^ {0,3}(?:[-*+]|\d+[.)]) +\S")


class _BlankBeforeLists(Preprocessor):
    def run(self, lines):
        out = []
        for line in lines:
            prev = out[-1] if out else ""
            if _ITEM.match(line) and prev.strip() and not _ITEM.match(prev) and not prev.startswith((" ", "\t")):
                out.append("")
            out.append(line)
        return out


class ListsAfterText(Extension):
    """A list directly under a line of text is a list (Markdown would fold it into the paragraph)."""

    def extendMarkdown(self, md):
        # After fenced code is stashed (priority 25), so code blocks are left alone.
        md.preprocessors.register(_BlankBeforeLists(md), "lists_after_text", 15)


# Before mkdocstrings' on_config, which copies the extension list for its docstring renderer.
@event_priority(100)
def on_config(config):
    config.markdown_extensions.append(ListsAfterText())
    return config


def _nav_paths(nav):
    for entry in nav or []:
        value = next(iter(entry.values())) if isinstance(entry, dict) else entry
        if isinstance(value, list):
            yield from _nav_paths(value)
        elif isinstance(value, str):
            yield value


# Before mkdocs-jupyter's on_files, which wraps the .ipynb files it finds in the collection.
@event_priority(100)
def on_files(files, config):
    root = Path(config.config_file_path).parent
    for path in _nav_paths(config.nav):
        if files.get_file_from_path(path) is not None:
            continue
        if path.startswith("api/") and path.endswith(".md"):
            module = path[len("api/") : -len(".md")]
            content = f"# `{PACKAGE}.{module}`\n\n::: {PACKAGE}.{module}\n"
            files.append(File.generated(config, path, content=content))
        elif path.startswith("notebooks/") and path.endswith(".ipynb"):
            # A plain File rooted at the repository (not File.generated): mkdocs-jupyter reads it
            # through abs_src_path, which a wrapped generated file does not forward.
            files.append(File(path, str(root), config.site_dir, config.use_directory_urls))
    return files
