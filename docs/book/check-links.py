#!/usr/bin/env python3
"""Check the relative links and includes of the README and of the book (docs/book/src).

mdBook does not fail on a link to a missing file, so CI runs this after `mdbook build docs/book`.
It checks, outside fenced code blocks and code spans:

* every relative Markdown link and image (`[text](target)`, `![alt](target)`, `[id]: target`,
  HTML `href=`/`src=`) of README.md, of every page under docs/book/src and of every file those
  pages `{{#include}}`: resolved against the directory of the file it is written in (as GitHub
  shows the repository), the target must exist inside the repository, and a `page.md#anchor`
  must name a heading of that page (slugs as mdBook and GitHub make them: lowercase, spaces to
  `-`, punctuation other than `-` and `_` dropped, `-1`, `-2`… for repeats);
* every `{{#include path}}` / `{{#include path:anchor}}` (the file, and its `ANCHOR: name`);
* links to `.md` files as the built book sees them: from a page, and from text included into a
  page (resolved against the page's directory, where the HTML lands), the target must be a page
  of SUMMARY.md, or the link is dead in the book;
* every page under docs/book/src is in SUMMARY.md.

Exits 1 listing every problem, 0 when everything resolves.
"""

import os
import re
import sys
import urllib.parse

BOOK = os.path.dirname(os.path.abspath(__file__))
SRC = os.path.join(BOOK, "src")
ROOT = os.path.dirname(os.path.dirname(BOOK))  # docs/book/ -> the repository

FENCE = re.compile(r"^ {0,3}(`{3,}|~{3,})")
INCLUDE = re.compile(r"(?<!\\)\{\{#(?:include|rustdoc_include)\s+([^}\s]+)\s*\}\}")
CODE_SPAN = re.compile(r"(`+)(.+?)(?<!`)\1(?!`)", re.S)
LINK = re.compile(
    r"\[(?:[^\[\]]|\[[^\[\]]*\])*\]"  # [text], one level of nested brackets
    r"\(\s*(<[^>\n]*>|[^()\s]*(?:\([^()\s]*\)[^()\s]*)*)"  # (target
    r"(?:\s+(?:\"[^\"]*\"|'[^']*'|\([^)]*\)))?\s*\)"  # "title")
)
REF_DEF = re.compile(r"^ {0,3}\[[^\]]+\]:\s*(<[^>]*>|\S+)", re.M)
HTML_ATTR = re.compile(r"\b(?:href|src)\s*=\s*\"([^\"]+)\"")
SCHEME = re.compile(r"^[A-Za-z][A-Za-z0-9+.-]*:")
ATX = re.compile(r"^ {0,3}(#{1,6})(?:[ \t]+(.*?))?(?:[ \t]+#+)?[ \t]*$")
SETEXT = re.compile(r"^ {0,3}(=+|-+)[ \t]*$")
HEADING_ID = re.compile(r"\s*\{#([^}\s]+)[^}]*\}\s*$")

problems = []


def rel(path):
    return os.path.relpath(path, ROOT)


def read(path):
    with open(path, encoding="utf-8") as f:
        return f.read()


def prose(text, spans=True):
    """The text with fenced code blocks (and code spans) blanked out, line numbers kept."""
    out, fence = [], None
    for line in text.split("\n"):
        m = FENCE.match(line)
        if fence:
            if m and m.group(1)[0] == fence[0] and len(m.group(1)) >= len(fence):
                fence = None
            out.append("")
        elif m:
            fence = m.group(1)
            out.append("")
        else:
            out.append(line)
    joined = "\n".join(out)
    if not spans:
        return joined
    return CODE_SPAN.sub(lambda m: re.sub(r"[^\n]", " ", m.group(0)), joined)


def split_include(arg):
    """`path`, `path:anchor`, `path:3`, `path:3:10` -> (path, anchor or None)."""
    parts = arg.split(":")
    path, rest = parts[0], parts[1:]
    if len(rest) == 1 and rest[0] and not rest[0].isdigit():
        return path, rest[0]
    return path, None


def anchor_lines(text, name):
    start = re.compile(r"ANCHOR:\s*" + re.escape(name) + r"\b")
    end = re.compile(r"ANCHOR_END:\s*" + re.escape(name) + r"\b")
    lines, inside, found = [], False, False
    for line in text.split("\n"):
        if not inside and start.search(line):
            inside = found = True
        elif inside and end.search(line):
            inside = False
        elif inside and "ANCHOR" not in line:
            lines.append(line)
    return "\n".join(lines) if found else None


def only_anchor(text, name):
    """The text with every line outside the anchor `name` blanked (line numbers kept)."""
    start = re.compile(r"ANCHOR:\s*" + re.escape(name) + r"\b")
    end = re.compile(r"ANCHOR_END:\s*" + re.escape(name) + r"\b")
    out, inside = [], False
    for line in text.split("\n"):
        if not inside and start.search(line):
            inside = True
            out.append("")
        elif inside and end.search(line):
            inside = False
            out.append("")
        else:
            out.append(line if inside else "")
    return "\n".join(out)


def expand(path, depth=0):
    """The file's text with its includes substituted, as mdBook renders it (for headings)."""
    text = read(path)
    if depth > 10:
        return text

    def sub(m):
        target, anchor = split_include(m.group(1))
        full = os.path.normpath(os.path.join(os.path.dirname(path), target))
        if not os.path.isfile(full):
            return ""
        body = expand(full, depth + 1)
        if anchor:
            return anchor_lines(body, anchor) or ""
        return body

    return INCLUDE.sub(sub, text)


def slug(text):
    text = re.sub(r"<[^>]+>", "", text)  # HTML tags
    text = re.sub(r"!?\[([^\]]*)\]\([^)]*\)", r"\1", text)  # links and images: their text
    text = text.replace("`", "").replace("*", "")
    out = []
    for ch in text.strip():
        if ch.isalnum() or ch in "-_":
            out.append(ch.lower() if ch.isascii() else ch)
        elif ch.isspace():
            out.append("-")
    return "".join(out)


_anchor_cache = {}


def anchors(path):
    if path not in _anchor_cache:
        ids, seen = set(), {}
        lines = prose(expand(path), spans=False).split("\n")
        for i, line in enumerate(lines):
            title = None
            m = ATX.match(line)
            if m:
                title = m.group(2) or ""
            elif i > 0 and lines[i - 1].strip() and SETEXT.match(line) and not ATX.match(lines[i - 1]):
                title = lines[i - 1]
            if title is None:
                continue
            explicit = HEADING_ID.search(title)
            if explicit:
                ids.add(explicit.group(1))
                continue
            base = slug(title)
            n = seen.get(base, 0)
            seen[base] = n + 1
            ids.add(base if n == 0 else "%s-%d" % (base, n))
        _anchor_cache[path] = ids
    return _anchor_cache[path]


def links(text):
    """(line number, target) of every link in the prose of a Markdown text."""
    body = prose(text)
    found = []
    for rx in (LINK, REF_DEF, HTML_ATTR):
        for m in rx.finditer(body):
            found.append((body.count("\n", 0, m.start(1)) + 1, m.group(1)))
    return sorted(found)


def includes(text):
    return [(text.count("\n", 0, m.start()) + 1, m.group(1)) for m in INCLUDE.finditer(text)]


def resolve(base_dir, target):
    """(path or None, anchor or None, error or None) for a link written in base_dir."""
    target = target.strip("<>")
    if not target or SCHEME.match(target) or target.startswith("//"):
        return None, None, None
    path, _, anchor = target.partition("#")
    path = urllib.parse.unquote(path.split("?")[0])
    if path.startswith("/"):
        return None, None, "absolute path: write it relative to the file"
    full = os.path.normpath(os.path.join(base_dir, path)) if path else None
    if full and os.path.relpath(full, ROOT).startswith(".."):
        return None, None, "points outside the repository"
    return full, anchor or None, None


def check_target(where, line, target, base_dir, self_path):
    full, anchor, error = resolve(base_dir, target)
    if error:
        problems.append("%s:%d: %s: %s" % (where, line, target, error))
        return None
    if full is None and anchor is None:
        return None  # external
    page = full or self_path
    if full and not os.path.exists(full):
        problems.append("%s:%d: %s: no such file %s" % (where, line, target, rel(full)))
        return None
    if anchor and page.endswith(".md") and os.path.isfile(page):
        if urllib.parse.unquote(anchor) not in anchors(page):
            problems.append("%s:%d: %s: no heading with the anchor #%s in %s"
                            % (where, line, target, anchor, rel(page)))
    return full


def summary_pages():
    path = os.path.join(SRC, "SUMMARY.md")
    pages = set()
    for line, target in links(read(path)):
        full, _, error = resolve(SRC, target)
        if error or not full:
            continue
        pages.add(full)  # a missing chapter is reported with the other links of SUMMARY.md
    return pages


def main():
    pages = summary_pages()
    book_files = []
    for d, _, files in os.walk(SRC):
        book_files += [os.path.join(d, f) for f in files if f.endswith(".md")]
    for f in sorted(book_files):
        if not f.endswith("SUMMARY.md") and f not in pages:
            problems.append("%s: not in SUMMARY.md, so not in the book" % rel(f))

    count = {"links": 0, "includes": 0}
    checked = set()  # files whose links were checked against their own directory

    def check_file(path):
        """Links of one file, against its own directory (the repository view)."""
        if path in checked:
            return
        checked.add(path)
        for line, target in links(read(path)):
            count["links"] += 1
            check_target(rel(path), line, target, os.path.dirname(path), path)

    def check_book_view(path, page, via, anchor=None):
        """.md links of `path` as they land in the built `page` (for included text)."""
        text = read(path)
        if anchor:
            text = only_anchor(text, anchor)
        for line, target in links(text):
            full, _, error = resolve(os.path.dirname(page), target)
            if error or not full or not full.endswith(".md"):
                continue
            if not via and not os.path.exists(full):
                continue  # already reported as a missing file
            if full not in pages:
                what = "included into %s, " % rel(page) if via else ""
                problems.append("%s:%d: %s: %sa dead link in the book (%s is not a page of "
                                "SUMMARY.md; link the book's page, or use a code span)"
                                % (rel(path), line, target, what, rel(full)))

    def walk_includes(path, page, depth=0):
        for line, arg in includes(read(path)):
            count["includes"] += 1
            target, anchor = split_include(arg)
            full = os.path.normpath(os.path.join(os.path.dirname(path), target))
            if not os.path.isfile(full):
                problems.append("%s:%d: {{#include %s}}: no such file %s"
                                % (rel(path), line, arg, rel(full)))
                continue
            if anchor and anchor_lines(read(full), anchor) is None:
                problems.append("%s:%d: {{#include %s}}: no ANCHOR: %s in %s"
                                % (rel(path), line, arg, anchor, rel(full)))
            if full.endswith(".md") and depth < 10:
                check_file(full)
                check_book_view(full, page, via=True, anchor=anchor)
                walk_includes(full, page, depth + 1)

    check_file(os.path.join(ROOT, "README.md"))
    for page in sorted(book_files):
        check_file(page)
        if not page.endswith("SUMMARY.md"):
            check_book_view(page, page, via=False)
        walk_includes(page, page)

    if problems:
        print("check-links: %d broken link(s) or include(s):" % len(problems))
        for p in problems:
            print("  " + p)
        return 1
    print("check-links: %d links and %d includes in %d files resolve"
          % (count["links"], count["includes"], len(checked)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
