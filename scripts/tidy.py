#!/usr/bin/env python3
"""The layout rules of docs/architecture.md, checked (CI runs this from .ci/run).

1. Crates by layer: a crate's normal dependencies on workspace crates all sit in a lower layer
   (dev-dependencies may reach sideways or down, never up). Every workspace crate has a layer.
2. Invariants: no crate below the daemon depends on tokio, even indirectly; the subscriber crate
   depends on serde and serde_json only; below the daemon no source file spawns a thread (the
   one exception is listed below with its reason).
3. No module file circles inside a crate: file A naming file B (`use crate::b`, `super::b`,
   `crate::B` re-exported from b, ...) and B naming A, directly or round a longer loop. Inline
   `#[cfg(test)]` modules do not count (a test may use anything).

Exits 1 and names every violation; prints one line per check when all hold.
Needs python3 and cargo (for `cargo metadata`); reads files only.
"""

import json
import os
import re
import subprocess
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

# Layer of every workspace crate, bottom up. A normal dependency must point to a lower number.
LAYERS = {
    "contactd-fri": 0,
    "contactd-realtime": 0,
    "contactd-gmm": 0,
    "contactd-ros2": 0,
    "contactd-hostcheck": 1,
    "contactd-recording": 1,
    "contactd-subscriber": 0,
    "contactd-test-support": 0,
    "contactd-sim": 2,
    "contactd-classifier": 2,
    "contactd-prior": 2,
    "contactd-emulator": 3,
    "contactd-daemon": 3,
    "contactd": 4,
    "contactd-tests": 5,
}
DAEMON = "contactd-daemon"
SUBSCRIBER = "contactd-subscriber"
SUBSCRIBER_DEPS = {"serde", "serde_json"}

# Thread spawns allowed below the daemon: (crate, file) -> why.
THREAD_EXCEPTIONS = {
    ("contactd-subscriber", "src/client.rs"): "the client's lease renewer runs in the subscriber's process",
    ("contactd-hostcheck", "src/measure.rs"): "contactd doctor's measurement threads run in the doctor's own process, never in the daemon's",
    ("contactd-hostcheck", "src/probe.rs"): "contactd doctor's scratch thread tries SCHED_FIFO so the caller's thread never changes policy",
}

# Module circles known and owned by another open issue: crate -> the files in the circle.
# The check fails if one of these is gone (so the list cannot go stale) or a new one appears.
KNOWN_CIRCLES = {
    # issue 17 (classifier training rewrite) breaks bank -> model -> train -> bank.
    "contactd-classifier": [{"src/bank.rs", "src/model.rs", "src/train.rs"}],
}

# Crates whose clippy.toml carries the disallowed-methods list (clocks, thread spawns,
# std::fs::write); the files must stay identical.
CLIPPY_TOMLS = ["crates/daemon/clippy.toml", "crates/subscriber/clippy.toml", "crates/contactd/clippy.toml"]

THREAD_RE = re.compile(r"\bthread::(spawn|Builder|scope)\b")


def metadata(no_deps):
    cmd = ["cargo", "metadata", "--format-version", "1"]
    if no_deps:
        cmd.append("--no-deps")
    out = subprocess.run(cmd, cwd=ROOT, check=True, capture_output=True, text=True).stdout
    return json.loads(out)


def check_layers(meta, errors):
    members = {p["name"]: p for p in meta["packages"]}
    for name in members:
        if name not in LAYERS:
            errors.append(f"crate {name}: not in scripts/tidy.py LAYERS; give it a layer")
    for name, pkg in members.items():
        if name not in LAYERS:
            continue
        for d in pkg["dependencies"]:
            dep = d["name"]
            if dep not in LAYERS or d.get("path") is None:
                continue
            if d["kind"] is None and LAYERS[dep] >= LAYERS[name]:
                errors.append(
                    f"crate {name} (layer {LAYERS[name]}) depends on {dep} "
                    f"(layer {LAYERS[dep]}): a crate may only depend on lower layers"
                )
            if d["kind"] == "dev" and LAYERS[dep] > LAYERS[name]:
                errors.append(
                    f"crate {name} (layer {LAYERS[name]}) has a dev-dependency on {dep} "
                    f"(layer {LAYERS[dep]}), above it"
                )
        if name == SUBSCRIBER:
            normal = {d["name"] for d in pkg["dependencies"] if d["kind"] is None}
            extra = normal - SUBSCRIBER_DEPS
            if extra:
                errors.append(
                    f"crate {SUBSCRIBER} depends on {sorted(extra)}: it may use only "
                    f"{sorted(SUBSCRIBER_DEPS)} (third parties depend on it alone)"
                )


def check_tokio(meta, errors):
    ids = {p["id"]: p["name"] for p in meta["packages"]}
    nodes = {n["id"]: n for n in meta["resolve"]["nodes"]}

    def normal_closure(pid):
        seen, todo = set(), [pid]
        while todo:
            cur = todo.pop()
            for d in nodes[cur]["deps"]:
                if any(k["kind"] is None for k in d["dep_kinds"]) and d["pkg"] not in seen:
                    seen.add(d["pkg"])
                    todo.append(d["pkg"])
        return {ids[i] for i in seen}

    for pid in meta["workspace_members"]:
        name = ids[pid]
        if LAYERS.get(name, 99) < LAYERS[DAEMON] or name == SUBSCRIBER:
            closure = normal_closure(pid)
            if "tokio" in closure:
                errors.append(f"crate {name} is below the daemon but depends on tokio")


def strip_test_modules(text):
    """Removes `#[cfg(test)] mod x { ... }` blocks (brace-matched; strings are rare enough in
    such headers that a plain count is right for this code base)."""
    out, i = [], 0
    pat = re.compile(r"#\[cfg\(test\)\]\s*(#\[[^\]]*\]\s*)*(pub(\([a-z]+\))?\s+)?mod\s+\w+\s*\{")
    while True:
        m = pat.search(text, i)
        if not m:
            out.append(text[i:])
            return "".join(out)
        out.append(text[i : m.start()])
        depth, j = 1, m.end()
        while j < len(text) and depth:
            if text[j] == "{":
                depth += 1
            elif text[j] == "}":
                depth -= 1
            j += 1
        i = j


def strip_comments(text):
    text = re.sub(r"//[^\n]*", "", text)
    return re.sub(r"/\*.*?\*/", "", text, flags=re.S)


class Crate:
    """The module tree of one crate: module path (tuple) -> file."""

    def __init__(self, src_dir, root_file):
        self.src = src_dir
        self.files = {}  # module path -> relative file
        self.reexports = {}  # (module path, name) -> module path it comes from
        self._walk((), root_file)

    def _walk(self, path, file):
        rel = os.path.relpath(file, os.path.dirname(self.src))
        self.files[path] = rel
        text = strip_comments(open(file, encoding="utf-8").read())
        here = os.path.dirname(file)
        is_mod_root = os.path.basename(file) in ("lib.rs", "main.rs", "mod.rs")
        base = here if is_mod_root else os.path.join(here, os.path.splitext(os.path.basename(file))[0])
        for m in re.finditer(r"^\s*(?:pub(?:\([^)]*\))?\s+)?mod\s+(\w+)\s*;", text, re.M):
            name = m.group(1)
            for cand in (os.path.join(base, name + ".rs"), os.path.join(base, name, "mod.rs")):
                if os.path.isfile(cand):
                    self._walk(path + (name,), cand)
                    break
        for m in re.finditer(r"^\s*pub\s+use\s+([\w:]+)::\{?([\w,\s]+)\}?\s*;", text, re.M):
            src = tuple(s for s in m.group(1).split("::") if s)
            for name in re.split(r"[\s,]+", m.group(2).strip()):
                if name:
                    self.reexports[(path, name)] = self._absolute(path, src)

    def _absolute(self, here, segs):
        segs = list(segs)
        if segs and segs[0] == "crate":
            cur = []
            segs = segs[1:]
        elif segs and segs[0] in ("self", "super"):
            cur = list(here)
            while segs and segs[0] in ("self", "super"):
                if segs.pop(0) == "super" and cur:
                    cur.pop()
        else:
            cur = list(here)
        return tuple(cur + segs)

    def resolve(self, segs):
        """The file a path names: the longest module prefix, or a re-export of its item."""
        for n in range(len(segs), -1, -1):
            mod = tuple(segs[:n])
            if mod in self.files:
                if n < len(segs) and (mod, segs[n]) in self.reexports:
                    target = self.reexports[(mod, segs[n])]
                    if target != mod:
                        return self.resolve(list(target) + list(segs[n + 1 :]))
                return self.files[mod]
        return None

    def edges(self):
        out = {}
        for path, rel in self.files.items():
            file = os.path.join(os.path.dirname(self.src), rel)
            text = strip_test_modules(strip_comments(open(file, encoding="utf-8").read()))
            # Facade lines (`mod x;`, `pub use x::Y;`) are not uses.
            text = re.sub(r"^\s*(pub(\([^)]*\))?\s+)?mod\s+\w+\s*;", "", text, flags=re.M)
            text = re.sub(r"^\s*pub\s+use\s+[^;]*;", "", text, flags=re.M)
            deps = set()
            uses = list(paths_in(text))
            # `use crate::plot;` makes `plot::x` name crate::plot::x in this file.
            aliases = {}
            for segs in uses:
                if segs[0] in ("crate", "super", "self") and len(segs) > 1:
                    target = self._absolute(path, segs)
                    if target in self.files:
                        aliases[segs[-1]] = list(target)
            for segs in uses:
                if segs[0] not in ("crate", "super", "self"):
                    if segs[0] in aliases:
                        segs = ["crate"] + aliases[segs[0]] + segs[1:]
                    elif path + (segs[0],) in self.files:
                        # A bare `child::x` path in a module that declares `child`.
                        segs = ["self"] + segs
                    else:
                        continue
                target = self.resolve(self._absolute(path, segs))
                if target and target != rel:
                    deps.add(target)
            out[rel] = deps
        return out


def paths_in(text):
    """Every `a::b::c` path, with `use a::{b, c::d}` groups expanded one level."""
    for m in re.finditer(r"\buse\s+([^;]+);", text):
        body = re.sub(r"\s+", "", m.group(1))
        g = re.match(r"([\w:]+?)::\{(.*)\}$", body)
        if g:
            prefix = g.group(1).split("::")
            depth, cur, parts = 0, "", []
            for ch in g.group(2):
                if ch == "," and depth == 0:
                    parts.append(cur)
                    cur = ""
                    continue
                depth += ch == "{"
                depth -= ch == "}"
                cur += ch
            parts.append(cur)
            for p in parts:
                p = re.split(r"::\{", p)[0]
                if p and p != "self":
                    yield prefix + [s for s in p.split("::") if s and s != "*"]
                elif p == "self":
                    yield prefix
        else:
            yield [s for s in body.split("::") if s and s != "*" and not s.startswith("{")]
    for m in re.finditer(r"\b((?:crate|super|self)(?:::\w+)+)", text):
        yield m.group(1).split("::")
    for m in re.finditer(r"(?<![\w:])([a-z_]\w*)::[A-Za-z_]\w*", text):
        yield [m.group(1)] + m.group(0).split("::")[1:]


def circles(graph):
    """Strongly connected components with more than one file (Tarjan)."""
    index, low, stack, on, out = {}, {}, [], set(), []
    counter = [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in graph.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = set()
            while True:
                w = stack.pop()
                on.discard(w)
                comp.add(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(comp)

    sys.setrecursionlimit(10000)
    for v in graph:
        if v not in index:
            visit(v)
    return out


def check_modules(meta, errors):
    for pkg in meta["packages"]:
        name = pkg["name"]
        crate_dir = os.path.dirname(pkg["manifest_path"])
        roots = [t["src_path"] for t in pkg["targets"] if set(t["kind"]) & {"lib", "bin"}]
        found = []
        for root in roots:
            crate = Crate(os.path.join(crate_dir, "src"), root)
            for c in circles(crate.edges()):
                if c not in found:
                    found.append(c)
        known = KNOWN_CIRCLES.get(name, [])
        for c in found:
            if c not in known:
                errors.append(f"crate {name}: module files in a circle: {' <-> '.join(sorted(c))}")
        for c in known:
            if c not in found:
                errors.append(
                    f"crate {name}: the known circle {sorted(c)} is gone; remove it from "
                    "KNOWN_CIRCLES in scripts/tidy.py"
                )


def check_threads(meta, errors):
    for pkg in meta["packages"]:
        name = pkg["name"]
        if LAYERS.get(name, 99) >= LAYERS[DAEMON]:
            continue
        crate_dir = os.path.dirname(pkg["manifest_path"])
        src = os.path.join(crate_dir, "src")
        for dirpath, _, files in os.walk(src):
            for f in files:
                if not f.endswith(".rs"):
                    continue
                path = os.path.join(dirpath, f)
                rel = os.path.relpath(path, crate_dir)
                text = strip_test_modules(strip_comments(open(path, encoding="utf-8").read()))
                if THREAD_RE.search(text) and (name, rel) not in THREAD_EXCEPTIONS:
                    errors.append(
                        f"crate {name}: {rel} spawns a thread; below the daemon only the "
                        "exceptions in scripts/tidy.py may"
                    )


def check_clippy_tomls(errors):
    texts = {}
    for rel in CLIPPY_TOMLS:
        path = os.path.join(ROOT, rel)
        if not os.path.isfile(path):
            errors.append(f"{rel} is missing (the disallowed-methods list)")
            continue
        texts[rel] = open(path, encoding="utf-8").read()
    if len(set(texts.values())) > 1:
        errors.append(f"{', '.join(CLIPPY_TOMLS)} differ; keep one list")
    for rel, text in texts.items():
        for method in ("Instant::now", "SystemTime::now", "thread::spawn", "fs::write"):
            if method not in text:
                errors.append(f"{rel} does not disallow {method}")


def main():
    errors = []
    check_clippy_tomls(errors)
    meta = metadata(no_deps=True)
    check_layers(meta, errors)
    check_modules(meta, errors)
    check_threads(meta, errors)
    check_tokio(metadata(no_deps=False), errors)
    if errors:
        for e in errors:
            print(f"tidy: {e}", file=sys.stderr)
        print(f"tidy: {len(errors)} violation(s)", file=sys.stderr)
        return 1
    print("tidy: crate layers hold (normal dependencies only point down)")
    print("tidy: no crate below the daemon depends on tokio; the subscriber crate uses serde only")
    print("tidy: below the daemon no file spawns a thread (listed exceptions aside)")
    print("tidy: no module file circles (listed known ones aside)")
    print("tidy: the clippy.toml disallowed-methods lists are in place and identical")
    return 0


if __name__ == "__main__":
    sys.exit(main())
