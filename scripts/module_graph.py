#!/usr/bin/env python3
"""The import graph of timtam-core's top-level modules, and its circles.

Reads every non-test source file under core/src (a file's `#[cfg(test)]` tail and
files named tests.rs are left out), collects the `crate::MODULE` paths it names
(in `use` trees and inline), and prints one line per module with the modules it
imports. Then it lists every strongly connected group of more than one module (an
import circle) and exits 1 if there is one; otherwise it prints the layers, each
module one above the highest it imports. So `python3 scripts/module_graph.py` is a
check as well as a listing. `--dot` prints the graph in Graphviz form instead.
"""

import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent / "core" / "src"


def top_module(path: Path) -> str:
    rel = path.relative_to(ROOT)
    if len(rel.parts) == 1:
        return rel.stem
    return rel.parts[0]


def code_of(path: Path) -> str:
    text = path.read_text(encoding="utf-8")
    # Everything after the first `#[cfg(test)]` is test code in this crate's layout.
    cut = text.find("#[cfg(test)]")
    if cut >= 0:
        text = text[:cut]
    # Comments (line and doc comments) name modules without importing them.
    text = re.sub(r"//[^\n]*", "", text)
    return text


def use_trees(code: str):
    """Yields the top-level modules a file names through `crate::`."""
    # `use crate::{a::X, b, c::{d, e}};` — the names right under the outer braces.
    for m in re.finditer(r"\bcrate::\{", code):
        depth, i, start = 1, m.end(), m.end()
        while i < len(code) and depth:
            if code[i] == "{":
                depth += 1
            elif code[i] == "}":
                depth -= 1
            i += 1
        inner = code[start : i - 1]
        depth, item = 0, ""
        for ch in inner + ",":
            if ch == "{":
                depth += 1
            elif ch == "}":
                depth -= 1
            if ch == "," and depth == 0:
                name = re.match(r"\s*([a-z_][a-z0-9_]*)", item)
                if name:
                    yield name.group(1)
                item = ""
            else:
                item += ch
    for m in re.finditer(r"\bcrate::([a-z_][a-z0-9_]*)", code):
        yield m.group(1)


def graph():
    modules = {top_module(p) for p in ROOT.rglob("*.rs") if p.name not in ("lib.rs",)}
    edges = {m: set() for m in modules}
    for path in sorted(ROOT.rglob("*.rs")):
        if path.name in ("lib.rs", "tests.rs"):
            continue
        source = top_module(path)
        for target in use_trees(code_of(path)):
            if target in modules and target != source:
                edges[source].add(target)
    return edges


def circles(edges):
    """Tarjan's strongly connected components of more than one module."""
    index, low, stack, on_stack, out = {}, {}, [], set(), []
    counter = [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on_stack.add(v)
        for w in sorted(edges[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            group = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                group.append(w)
                if w == v:
                    break
            if len(group) > 1:
                out.append(sorted(group))

    sys.setrecursionlimit(10000)
    for v in sorted(edges):
        if v not in index:
            visit(v)
    return out


def main():
    edges = graph()
    if "--dot" in sys.argv:
        print("digraph core {")
        for source in sorted(edges):
            for target in sorted(edges[source]):
                print(f'  "{source}" -> "{target}";')
        print("}")
        return 0
    for source in sorted(edges):
        print(f"{source:<11} -> {', '.join(sorted(edges[source])) or '(nothing)'}")
    found = circles(edges)
    if not found:
        # Each module one layer above the highest it imports: the stack ARCHITECTURE.md
        # draws, bottom first.
        layer = {}

        def height(m):
            if m not in layer:
                layer[m] = 1 + max((height(t) for t in edges[m]), default=-1)
            return layer[m]

        for m in edges:
            height(m)
        print()
        for k in range(max(layer.values()) + 1):
            print(f"layer {k}: {', '.join(sorted(m for m in layer if layer[m] == k))}")
    if found:
        print()
        for group in found:
            print("circle:", " <-> ".join(group))
        return 1
    print("\nno import circles between the core's top-level modules")
    return 0


if __name__ == "__main__":
    sys.exit(main())
