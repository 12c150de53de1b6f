"""A scan sees the daemon only through its declared interface (rigd.daemon.scan.ScanContext):
the Daemon provides every member, scan.py uses no other, and nobody reaches into a scan's
pipeline workers or another object's private attributes."""

from __future__ import annotations

import ast
import inspect
from pathlib import Path

from rigd.config import parse_config
from rigd.daemon import scan as scan_mod
from rigd.daemon import service
from rigd.daemon.scan import ScanContext

ROOT = Path(__file__).resolve().parents[1]


def _members(proto) -> set[str]:
    names = set(getattr(proto, "__annotations__", {}))
    names |= {n for n, v in vars(proto).items() if callable(v) and not n.startswith("_")}
    return names


def test_the_daemon_provides_the_whole_scan_context(tmp_path):
    cfg = parse_config({"rigs": [{"height_cm": 35, "tof": {"host": "127.0.0.1"}}],
                        "storage": {"directory": str(tmp_path)}})
    d = service.Daemon(cfg, socket_path=False, qr=False)
    members = _members(ScanContext)
    assert {"cfg", "event", "make_writer", "label_path", "transition", "scan_ended"} <= members
    missing = sorted(m for m in members if not hasattr(d, m))
    assert not missing, f"Daemon lacks {missing}"
    for m in members:  # methods keep the declared parameters
        want = getattr(ScanContext, m, None)
        if callable(want):
            assert list(inspect.signature(getattr(d, m)).parameters) == \
                list(inspect.signature(want).parameters)[1:], m
    assert d.cameras().keys() == {"rig0.colour", "rig0.tof"} and d.label_path("rig0", event=print,
                                                                                set_plant=print) is None


def _attr_uses(tree: ast.AST, base: str) -> set[str]:
    """Attributes read off ``base`` or ``self.base``."""
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute):
            v = node.value
            if (isinstance(v, ast.Name) and v.id == base) or (
                    isinstance(v, ast.Attribute) and v.attr == base and isinstance(v.value, ast.Name)
                    and v.value.id == "self"):
                out.add(node.attr)
    return out


def test_a_scan_uses_nothing_of_the_daemon_but_its_context():
    tree = ast.parse((ROOT / "rigd/daemon/scan.py").read_text())
    used = _attr_uses(tree, "ctx")
    assert used, "the scan module reads its context as ctx / self.ctx"
    assert used <= _members(ScanContext), sorted(used - _members(ScanContext))
    assert not inspect.getsource(scan_mod).count("self.d."), "no back door to the daemon object"


def test_no_private_reach_and_no_reach_into_the_pipeline_workers():
    for rel in ("rigd/daemon/scan.py", "rigd/daemon/service.py", "rigd/daemon/labels.py"):
        tree = ast.parse((ROOT / rel).read_text())
        for node in ast.walk(tree):
            if isinstance(node, ast.Attribute) and node.attr.startswith("_") and not node.attr.startswith("__"):
                v = node.value
                assert isinstance(v, ast.Name) and v.id in ("self", "cls"), \
                    f"{rel}:{node.lineno}: reaches into another object's {node.attr}"
        src = (ROOT / rel).read_text()
        assert ".workers" not in src, f"{rel}: the pipeline's workers are its own (use its stats API)"
