"""The package layout: no import cycle in either package, backbones only behind the registry, and
the core `rewardlang` language never depends on the trainer (only the command line sits above both)."""

import ast
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("rewardlang", "rcrl_backend")


def _modules() -> dict[str, Path]:
    out = {}
    for pkg in PACKAGES:
        for path in (ROOT / pkg).rglob("*.py"):
            parts = path.relative_to(ROOT).with_suffix("").parts
            out[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    return out


def _imports(name: str, path: Path, known) -> set[str]:
    """Every module of the two packages that `name` imports anywhere (function bodies included)."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            found |= {alias.name for alias in node.names}
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                base = ".".join(package.split(".")[: len(package.split(".")) - node.level + 1] + ([base] if base else []))
            found |= {f"{base}.{alias.name}" if f"{base}.{alias.name}" in known else base for alias in node.names}
    return {m for m in found if m in known and m != name}


def _graph():
    known = _modules()
    return {name: _imports(name, path, known) for name, path in known.items()}


def test_no_module_of_either_package_is_part_of_an_import_cycle():
    graph = _graph()
    cycles, state = [], {}

    def visit(node, stack):
        state[node] = "open"
        stack.append(node)
        for nxt in sorted(graph[node]):
            if state.get(nxt) == "open":
                cycles.append(stack[stack.index(nxt):] + [nxt])
            elif nxt not in state:
                visit(nxt, stack)
        stack.pop()
        state[node] = "done"

    for node in sorted(graph):
        if node not in state:
            visit(node, [])
    assert not cycles, "import cycles: " + "; ".join(" -> ".join(c) for c in cycles)


def test_only_the_agents_package_names_a_backbone():
    from rcrl_backend import agents

    graph = _graph()
    packages = tuple(f"rcrl_backend.agents.{n}" for n in agents.names())
    backbones = {m for m in graph if m.startswith(packages)}  # each backbone's package: agent, networks, encoder
    assert all((ROOT / p.replace(".", "/") / "__init__.py").exists() for p in packages), "one package per backbone"
    users = {name: deps & backbones for name, deps in graph.items()
             if not name.startswith("rcrl_backend.agents")}
    for script in ("learning.py", "train_throughput.py", "reward_throughput.py"):
        tree = ast.parse((ROOT / "benchmarks" / script).read_text())
        users[script] = {a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names} | {
            n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)}
        users[script] &= backbones
    assert not {k: v for k, v in users.items() if v}


def test_the_language_core_never_imports_the_trainer():
    graph = _graph()
    core = [n for n in graph if n.startswith("rewardlang")]  # its command line included: see the next test
    assert not {n: d for n in core if (d := {m for m in graph[n] if m.startswith("rcrl_backend")})}
    # and at run time: compiling a spec loads no module of the backend
    code = ("import sys, rewardlang; rewardlang.compile(rewardlang.load('specs/dmc/cheetah_run.rew')); "
            "print(sorted(m for m in sys.modules if m.startswith('rcrl_backend')))")
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


def test_the_backends_commands_reach_the_command_line_through_an_entry_point():
    from importlib.metadata import entry_points

    from rewardlang.cli import app

    points = {ep.value for ep in entry_points(group="rewardlang.commands")}
    assert points == {"rcrl_backend.cli:register"}
    assert {"train", "eval", "finetune", "sweep", "report"} <= {c.name or c.callback.__name__ for c in app.registered_commands}


def test_one_usage_error_and_the_exit_codes_in_one_module():
    defined = {}
    for name, path in _modules().items():
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ClassDef) and node.name == "UsageError":
                defined.setdefault("UsageError", []).append(name)
            targets = node.targets if isinstance(node, ast.Assign) else []
            for target in targets:
                for leaf in ast.walk(target):
                    if isinstance(leaf, ast.Name) and leaf.id.startswith("EXIT_"):
                        defined.setdefault(leaf.id, []).append(name)
    assert defined and all(where == ["rewardlang.errors"] for where in defined.values()), defined
    import rcrl_backend.errors
    import rewardlang.errors

    assert rcrl_backend.errors.UsageError is rewardlang.errors.UsageError


def test_importing_the_backend_or_its_command_line_loads_no_jax():
    code = "import sys, rcrl_backend, rcrl_backend.cli; print('jax' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_the_declared_dependencies_are_exactly_what_the_packages_import():
    """Every import is a main dependency or one of an extra (`onnx`, `sweep`, `video`, `wandb`, `mlflow`: imported where the
    feature is used, with an error that names the extra), and every main dependency is imported."""
    import importlib.metadata
    import re
    import tomllib

    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    name = lambda d: re.split(r"[\[<>=~! ]", d)[0].lower().replace("_", "-")  # noqa: E731
    declared = {name(d) for d in project["dependencies"]}
    extras = {name(d) for group in ("onnx", "sweep", "video", "wandb", "mlflow")
              for d in project["optional-dependencies"][group]}
    imported = set()
    for path in _modules().values():
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                imported |= {a.name.split(".")[0] for a in node.names}
            elif isinstance(node, ast.ImportFrom) and not node.level:
                imported.add(node.module.split(".")[0])
    third_party = imported - set(sys.stdlib_module_names) - set(PACKAGES)
    dists = importlib.metadata.packages_distributions()
    provides = {m: {d.lower().replace("_", "-") for d in dists[m]} for m in third_party}
    assert not {m for m, ds in provides.items() if not ds & (declared | extras)}, "imported but not declared"
    constraints = {"ml-dtypes"}  # JAX's, declared only to keep a release away (pyproject.toml says why)
    assert not {d for d in declared - constraints if not any(d in ds for ds in provides.values())}, \
        "declared, never imported"


def test_only_the_command_line_touches_process_wide_state():
    """Signal handlers and JAX's global configuration are the command line's business: the library
    (what `rcrl_backend.train` runs in a notebook) calls neither."""
    offenders = []
    for name, path in _modules().items():
        if name in ("rcrl_backend.cli", "rewardlang.cli"):
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute):
                target = ast.unparse(node.func)
                if target in ("signal.signal", "jax.config.update") or target.endswith("config.update"):
                    offenders.append(f"{name}: {target}")
    assert not offenders


def test_train_returns_one_type_whatever_its_arguments():
    """A run, or a group of seeds' runs with a run's interface (and both iterate over their runs)."""
    import inspect

    from rcrl_backend import api

    assert inspect.signature(api.train).return_annotation == "Run"
    assert issubclass(api.RunGroup, api.Run)
    public = {n for n, v in vars(api.Run).items() if not n.startswith("_") or n in ("__iter__", "__len__")}
    assert public <= set(dir(api.RunGroup))


def test_the_protocol_declares_every_optional_feature_and_nothing_probes_for_one():
    from rcrl_backend import agents

    base = agents.Agent
    assert base.observations == ("state",) and base.multitask is False and base().reward_normalizer(None) is None
    assert all(isinstance(agents.get(n), base) for n in agents.names())
    features = {"reward_normalizer", "multitask", "observations", "per_episode"}
    probes = []
    for name, path in _modules().items():
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Call) and ast.unparse(node.func) in ("getattr", "hasattr") and \
                    any(isinstance(a, ast.Constant) and a.value in features for a in node.args):
                probes.append(f"{name}: {ast.unparse(node)}")
    assert not probes


def test_relabelling_has_one_home_and_no_backbone_relabels():
    """Backbones receive plain batches: none imports the relabeller, computes an agent-step reward
    from stored values or reads the batch layout; the batch-size rule is `AgentConfig.layout` alone."""
    from rcrl_backend import agents

    graph = _graph()
    packages = tuple(f"rcrl_backend.agents.{n}" for n in agents.names())
    relabelling = {"rcrl_backend.relabel", "rcrl_backend.tasks"}
    assert not {m: graph[m] & relabelling for m in graph if m.startswith(packages) and graph[m] & relabelling}
    for name, path in _modules().items():
        text = path.read_text()
        if name.startswith(packages):
            assert "agent_step_reward" not in text and '"stored"' not in text and "layout" not in text, name
        if name != "rcrl_backend.agents.protocol":
            assert "nominal_batch +" not in text, f"{name} rewrites the batch size"


def test_lowered_nodes_are_read_by_their_named_fields_only():
    """Outside `codegen/nodes.py`, no module of the compiler takes a lowered node apart by
    position (`node[2]`, `a[3][0]`): `tag`, `meta`, `children`, `left`, `right`, `operand` do."""
    import re

    readers = [ROOT / "rewardlang" / "analysis.py", *(ROOT / "rewardlang" / "codegen").glob("*.py"),
               ROOT / "rewardlang" / "builtins" / "__init__.py"]
    by_position = re.compile(r"\b(node|n|arg|coef|tree|link|last|nxt|vam|sigmoid|bounds)\[[0-9]:?\]|\[[0-9]\]\[[0-9]\]")
    found = [f"{p.name}:{i}: {line.strip()}" for p in readers if p.name != "nodes.py"
             for i, line in enumerate(p.read_text().splitlines(), 1) if by_position.search(line)]
    assert not found, "\n".join(found)
