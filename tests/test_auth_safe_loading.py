"""Nothing chip_vla loads can run code: every ``torch.load`` outside ``chip_vla/chip/`` (the CHIP issue's
package) passes ``weights_only=True``, no module unpickles, and ``np.load`` never allows pickles."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent / "chip_vla"


def _calls(tree: ast.AST):
    for node in ast.walk(tree):
        if isinstance(node, ast.Call):
            f = node.func
            name = f"{getattr(f.value, 'id', '?')}.{f.attr}" if isinstance(f, ast.Attribute) else getattr(f, "id", "")
            yield name, {k.arg: k.value for k in node.keywords}, node


def test_no_loader_outside_chip_can_execute_code() -> None:
    bad, torch_loads = [], 0
    for path in sorted(ROOT.rglob("*.py")):
        if "chip" in path.relative_to(ROOT).parts[:1]:
            continue
        for name, kw, node in _calls(ast.parse(path.read_text(encoding="utf-8"))):
            where = f"{path.relative_to(ROOT.parent)}:{node.lineno}"
            if name == "torch.load":
                torch_loads += 1
                v = kw.get("weights_only")
                if not (isinstance(v, ast.Constant) and v.value is True):
                    bad.append(f"{where}: torch.load without weights_only=True")
            elif name in ("pickle.load", "pickle.loads", "dill.load", "cloudpickle.load"):
                bad.append(f"{where}: {name}")
            elif name == "np.load":
                v = kw.get("allow_pickle")
                if isinstance(v, ast.Constant) and v.value is True:
                    bad.append(f"{where}: np.load(allow_pickle=True)")
    assert torch_loads >= 2  # the scan sees the checkpoint loaders
    assert bad == []
