#!/usr/bin/env python3
"""Fails when the modules of a crate import each other in a circle.

Usage: check-module-cycles.py CRATE_SRC_DIR...

Each file of a crate is one module (`lib.rs` the root, `a/mod.rs` and `a.rs` the module `a`,
`a/b.rs` the module `a::b`). Module A depends on module B when A names an item of B by path
(`use crate::b::Item`, `super::b::f()`, `crate::b::Item` in code). A path that stops at a
parent module goes through the parent's `pub use` re-exports to the child that defines the
item, so `use crate::low::Policy` counts as a use of the file `Policy` lives in. A module's
`mod` declarations, and a parent re-exporting its children, are not uses.

A circle (a strongly connected set of two or more modules) is printed with the lines that make
it, and the exit status is 1. Tests (`#[cfg(test)]` modules and `tests/`) are not looked at.
"""

import re
import sys
from pathlib import Path

IDENT = r"[A-Za-z_][A-Za-z0-9_]*"


def module_of(src: Path, file: Path) -> tuple[str, ...]:
    parts = list(file.relative_to(src).with_suffix("").parts)
    if parts[-1] in ("lib", "main", "mod"):
        parts.pop()
    return tuple(parts)


def strip(text: str) -> str:
    """The code without comments, string literals or `#[cfg(test)]` modules."""
    text = re.sub(r'r#*"(?:.|\n)*?"#*', '""', text)
    text = re.sub(r'"(?:\\.|[^"\\])*"', '""', text)
    text = re.sub(r"'(?:\\.|[^'\\])'", "''", text)
    text = re.sub(r"//[^\n]*", "", text)
    text = re.sub(r"/\*(?:.|\n)*?\*/", "", text)
    # A test module runs to the end of the file in this code base (rustfmt keeps it last).
    m = re.search(r"#\[cfg\(test\)\]\s*(pub(\([^)]*\))?\s+)?mod\s+\w+\s*\{", text)
    return text[: m.start()] if m else text


def use_paths(code: str) -> list[tuple[str, int, bool]]:
    """Every path a `use` declares, expanded (`a::{b, c::d}` gives `a::b`, `a::c::d`), and
    whether the `use` is a public re-export."""
    out = []
    for m in re.finditer(r"\b(pub(?:\([^)]*\))?\s+)?use\s+([^;]+);", code):
        line = code.count("\n", 0, m.start()) + 1
        for p in expand(re.sub(r"\s+", "", m.group(2))):
            out.append((p, line, m.group(1) is not None))
    return out


def expand(tree: str) -> list[str]:
    i = tree.find("{")
    if i < 0:
        return [tree.split(" as ")[0]]
    prefix, body = tree[:i], tree[i + 1 : tree.rfind("}")]
    items, depth, start = [], 0, 0
    for j, ch in enumerate(body):
        if ch == "{":
            depth += 1
        elif ch == "}":
            depth -= 1
        elif ch == "," and depth == 0:
            items.append(body[start:j])
            start = j + 1
    items.append(body[start:])
    return [p for it in items if it for p in expand(prefix + it)]


def inline_paths(code: str, children: list[str]) -> list[tuple[str, int, bool]]:
    """Paths in code: from `crate`, `super` or `self`, or from a child module's name."""
    out = []
    roots = "|".join(["crate", "super", "self"] + children)
    pattern = rf"(?<![\w:])(?:{roots})(?:::{IDENT})+"
    for m in re.finditer(pattern, code):
        before = code[max(0, m.start() - 80) : m.start()]
        if re.search(r"\buse\s+[^;]*$", before):
            continue
        out.append((m.group(0), code.count("\n", 0, m.start()) + 1, False))
    return out


def absolute(path: str, here: tuple[str, ...], files) -> tuple[str, ...] | None:
    parts = path.replace("r#", "").split("::")
    parts = [p for p in parts if p]
    if not parts:
        return None
    base = list(here)
    if parts[0] == "crate":
        base, parts = [], parts[1:]
    elif parts[0] in ("self", "super"):
        while parts and parts[0] in ("self", "super"):
            if parts[0] == "super":
                if not base:
                    return None
                base.pop()
            parts = parts[1:]
    elif here + (parts[0],) not in files:
        return None  # another crate, or a local name
    return tuple(base + parts)


def main() -> int:
    failed = False
    for src in map(Path, sys.argv[1:]):
        files = {module_of(src, f): f for f in sorted(src.rglob("*.rs")) if "bin" not in f.parts}
        codes = {m: strip(f.read_text()) for m, f in files.items()}
        # Items each module re-exports from its children: (module, item) -> child module.
        reexports: dict[tuple[tuple[str, ...], str], tuple[str, ...]] = {}
        for m, code in codes.items():
            for stmt in re.finditer(r"\bpub(?:\([^)]*\))?\s+use\s+([^;]+);", code):
                for p in expand(re.sub(r"\s+", "", stmt.group(1))):
                    parts = p.split("::")
                    target = absolute(p, m, files) if parts[0] in ("crate", "self", "super") \
                        else m + tuple(parts)
                    if target:
                        owner = longest(files, target)
                        if owner and owner != m:
                            reexports[(m, target[-1])] = owner

        def resolve(target: tuple[str, ...]) -> tuple[str, ...] | None:
            owner = longest(files, target)
            seen = set()
            while owner is not None and len(target) > len(owner) and (owner, target[len(owner)]) in reexports:
                key = (owner, target[len(owner)])
                if key in seen:
                    break
                seen.add(key)
                owner = reexports[key]
            return owner

        edges: dict[tuple[str, ...], dict[tuple[str, ...], list[int]]] = {m: {} for m in files}
        for m, code in codes.items():
            children = [c[-1] for c in files if c[:-1] == m and c]
            for path, line, reexport in use_paths(code) + inline_paths(code, children):
                target = absolute(path, m, files)
                if target is None:
                    continue
                owner = resolve(target)
                if owner is None or owner == m:
                    continue
                # A parent re-exporting its own child's items offers them; it does not use them.
                if reexport and owner[: len(m)] == m:
                    continue
                edges[m].setdefault(owner, []).append(line)
        for scc in strongly_connected(edges):
            if len(scc) < 2:
                continue
            failed = True
            names = sorted("::".join(s) or "crate" for s in scc)
            print(f"{src}: these modules import each other: {', '.join(names)}")
            for a in sorted(scc):
                for b, lines in sorted(edges[a].items()):
                    if b in scc:
                        print(f"  {files[a]}:{lines[0]} uses {'::'.join(b) or 'crate'}")
    return 1 if failed else 0


def longest(files, target):
    for n in range(len(target), -1, -1):
        if target[:n] in files:
            return target[:n]
    return None


def strongly_connected(edges):
    index, low, stack, on, out = {}, {}, [], set(), []
    counter = [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in edges[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            scc = set()
            while True:
                w = stack.pop()
                on.discard(w)
                scc.add(w)
                if w == v:
                    break
            out.append(scc)

    sys.setrecursionlimit(10000)
    for v in edges:
        if v not in index:
            visit(v)
    return out


if __name__ == "__main__":
    sys.exit(main())
