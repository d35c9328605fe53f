#!/usr/bin/env python3
"""Checks the workspace's structure: no import cycle between the files of a crate or between
its top-level modules, and no function longer than 100 lines outside tests and the synthetic
scene tables. Exits 1, naming each finding, when one is found.

An edge A -> B is a `use crate::...`, `use super::...` or an inline `crate::`/`super::` path
in file A that resolves to module file B; `#[cfg(test)]` modules and comments are left out.
Usage: python3 .ci/layout.py (from the workspace root)."""
import os
import re
import sys

# Each crate root: (the folder its module paths start from, sub-folders that are other crates).
CRATES = [
    ("runtime/src", ("bin",)),
    ("runtime/src/bin/lidarseg", ()),
    ("export/src", ()),
    ("tests/src", ()),
]
LONGEST = 100
# The synthetic scene tables: one long literal table each, not logic.
TABLES = {("export/src/synth/scene.rs", "frontage"), ("export/src/synth/scene.rs", "sidewalk_furniture")}


def strip_comments_and_strings(text):
    text = re.sub(r"//[^\n]*", "", text)
    text = re.sub(r"/\*.*?\*/", "", text, flags=re.S)
    return re.sub(r'"(\\.|[^"\\])*"', '""', text)


def block_end(text, open_brace):
    """Index just past the brace that closes the one at `open_brace`."""
    depth, j = 0, open_brace
    while j < len(text):
        if text[j] == "{":
            depth += 1
        elif text[j] == "}":
            depth -= 1
            if depth == 0:
                return j + 1
        j += 1
    return j


def without_tests(text):
    out, i = [], 0
    pattern = re.compile(r"#\[cfg\(test\)\]\s*(pub\s+)?mod\s+\w+\s*\{")
    while (m := pattern.search(text, i)) is not None:
        out.append(text[i : m.start()])
        i = block_end(text, m.end() - 1)
    out.append(text[i:])
    return "".join(out)


def source(path):
    with open(path, encoding="utf-8") as f:
        return without_tests(strip_comments_and_strings(f.read()))


def modules(root, skip):
    found = {}
    for folder, dirs, files in os.walk(root):
        dirs[:] = [d for d in dirs if os.path.relpath(os.path.join(folder, d), root) not in skip]
        for name in files:
            if not name.endswith(".rs"):
                continue
            path = os.path.join(folder, name)
            parts = os.path.relpath(path, root)[:-3].split(os.sep)
            if parts[-1] in ("mod", "lib", "main"):
                parts = parts[:-1]
            found[tuple(parts)] = path
    return found


def expand(tree):
    """`a::{b, c::{d, e}}` -> [`a::b`, `a::c::d`, `a::c::e`]."""
    tree = re.sub(r"\s+", "", re.sub(r"\s+as\s+\w+", "", tree))
    out = []

    def walk(prefix, items):
        depth, current, parts = 0, "", []
        for ch in items:
            depth += ch == "{"
            depth -= ch == "}"
            if ch == "," and depth == 0:
                parts.append(current)
                current = ""
            else:
                current += ch
        parts.append(current)
        for part in filter(None, parts):
            if "{" in part:
                i = part.index("{")
                walk(prefix + part[:i], part[i + 1 : part.rindex("}")])
            else:
                out.append(prefix + part)

    walk("", tree)
    return out


def resolve(mods, here, path):
    segments = [s for s in path.split("::") if s]
    if not segments or segments[0] not in ("crate", "super", "self"):
        return None
    base = [] if segments[0] == "crate" else list(here)
    if segments[0] == "crate":
        segments = segments[1:]
    while segments and segments[0] in ("super", "self"):
        if segments[0] == "super":
            base = base[:-1]
        segments = segments[1:]
    best = tuple(base) if tuple(base) in mods else None
    for s in segments:
        base.append(s)
        if tuple(base) not in mods:
            break
        best = tuple(base)
    return best


def graph(root, skip):
    mods = modules(root, skip)
    edges = {}
    for module, path in mods.items():
        text = source(path)
        targets = set()
        for m in re.finditer(r"\buse\s+((?:crate|super|self)::[^;]+);", text):
            for p in expand(m.group(1)):
                targets.add(resolve(mods, module, p))
        for m in re.finditer(r"\b((?:crate|super)(?:::\w+)+)", text):
            targets.add(resolve(mods, module, m.group(1)))
        edges[module] = {t for t in targets if t is not None and t != module}
    return mods, edges


def cycles(edges):
    """Strongly connected components of more than one node (Tarjan)."""
    index, low, stack, on_stack, found = {}, {}, [], set(), []
    counter = [0]

    def strong(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on_stack.add(v)
        for w in edges.get(v, ()):
            if w not in index:
                strong(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    sys.setrecursionlimit(10000)
    for v in list(edges):
        if v not in index:
            strong(v)
    return found


def long_functions(root, skip):
    for module, path in modules(root, skip).items():
        text = source(path)
        for m in re.finditer(r"\bfn\s+(\w+)[^;{]*\{", text):
            lines = text[m.start() : block_end(text, m.end() - 1)].count("\n") + 1
            if lines > LONGEST and (path, m.group(1)) not in TABLES:
                yield f"{path}: fn {m.group(1)} is {lines} lines (at most {LONGEST})"


def main():
    findings = []
    for root, skip in CRATES:
        mods, edges = graph(root, skip)
        for component in cycles(edges):
            findings.append("import cycle: " + " <-> ".join(mods[m] for m in component))
        folders = {}
        for module, targets in edges.items():
            for t in targets:
                if module and t and module[0] != t[0]:
                    folders.setdefault(module[0], set()).add(t[0])
        for component in cycles(folders):
            findings.append(f"folder cycle in {root}: " + " <-> ".join(component))
        findings.extend(long_functions(root, skip))
    for finding in findings:
        print(finding)
    print(f"layout: {len(findings)} finding(s)")
    return 1 if findings else 0


if __name__ == "__main__":
    sys.exit(main())
