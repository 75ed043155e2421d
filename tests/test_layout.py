"""The package layout: no import cycles, figures only read files, no pointer outside the repo."""

import ast
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("jaxuav", "train", "figures")


def project_imports() -> dict[str, set[str]]:
    """Module -> project modules it imports, at module level or inside functions."""
    graph = {}
    for package in PACKAGES:
        for path in (ROOT / package).rglob("*.py"):
            parts = path.relative_to(ROOT).with_suffix("").parts
            module = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
            graph[module] = list(ast.walk(ast.parse(path.read_text())))
    modules = set(graph)

    def targets(nodes):
        # "from pkg import name" imports the module pkg.name when there is one, else pkg.
        out = set()
        for node in nodes:
            if isinstance(node, ast.Import):
                out |= {alias.name for alias in node.names}
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                for alias in node.names:
                    sub = f"{node.module}.{alias.name}"
                    out.add(sub if sub in modules else node.module)
        return out

    return {m: {t for t in targets(n) if t in modules and t != m} for m, n in graph.items()}


def test_no_import_cycles():
    graph = project_imports()
    state = {}

    def visit(module, path):
        state[module] = "open"
        for target in graph[module]:
            if state.get(target) == "open":
                raise AssertionError(" -> ".join([*path, module, target]))
            if target not in state:
                visit(target, [*path, module])
        state[module] = "done"

    for module in sorted(graph):
        if module not in state:
            visit(module, [])


def test_figures_import_no_trainer_code():
    graph = project_imports()
    for module, targets in graph.items():
        if module.startswith("figures") and module not in ("figures.episode", "figures.parked"):
            # figures.episode plays a saved policy; figures.parked reads a run's start
            # points from its environment: the figures that need the trainer's modules.
            # train.run.io and train.run.metrics_log read run files, train.run.errors
            # ends a command: none of them is trainer code.
            allowed = ("train.run.io", "train.run.metrics_log", "train.run.errors")
            assert all(t in allowed or t.startswith("figures") for t in targets), targets


def test_nothing_points_outside_the_repository():
    files = subprocess.run(
        ["git", "ls-files"], cwd=ROOT, capture_output=True, text=True, check=True
    ).stdout.split()
    marker = "../" + "shared"
    offenders = [
        f for f in files if (ROOT / f).is_file() and marker in (ROOT / f).read_text(errors="ignore")
    ]
    assert not offenders, offenders


def test_functions_are_short_enough_to_read_at_once():
    """No function in jaxuav/ or train/ over 80 lines unless its docstring says why."""
    long = []
    for package in ("jaxuav", "train"):
        for path in (ROOT / package).rglob("*.py"):
            for node in ast.walk(ast.parse(path.read_text())):
                if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                    lines = node.end_lineno - node.lineno + 1
                    reason = "long because" in (ast.get_docstring(node) or "").lower()
                    if lines > 80 and not reason:
                        long.append(f"{path.relative_to(ROOT)}:{node.lineno} {node.name} {lines}")
    assert not long, long


def test_the_trainer_imports_nothing_of_figures():
    """train/ draws its end-of-run figures through ``python -m figures.draw`` (a child)."""
    graph = project_imports()
    offenders = {
        m: t
        for m, t in graph.items()
        if m.startswith("train") and any(x.startswith("figures") for x in t)
    }
    assert not offenders, offenders


def test_the_algorithms_import_no_run_machinery():
    """train.algos and train.optim know nothing of placement, processes or checkpoints."""
    graph = project_imports()
    for module, targets in graph.items():
        if module.startswith(("train.algos", "train.optim")):
            assert not any(t.startswith("train.run") for t in targets), (module, targets)
        if module.startswith("train.optim"):
            assert not any(t.startswith("train.algos") for t in targets), (module, targets)


def test_no_algorithm_function_takes_an_adam_count_or_phase():
    """The optimiser's count and phase reach the algorithms only inside its bound views."""
    offenders = []
    for path in (ROOT / "train" / "algos").glob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.FunctionDef):
                names = {a.arg for a in node.args.args + node.args.kwonlyargs}
                if names & {"count", "phase", "phases"}:
                    offenders.append(f"{path.name}:{node.name}")
    # with_adam_count sets the count on purpose (benchmarks start a later phase with it).
    assert offenders == ["dqn.py:with_adam_count"], offenders


def test_every_registered_learner_provides_what_the_runner_calls():
    """docs/layout.md "What a new learner provides": the driver reaches a family only so."""
    from train.algos.registry import FAMILIES
    from train.config import LEARNERS

    assert set(FAMILIES) == set(LEARNERS)
    for module in set(FAMILIES.values()):
        for name in ("make_chunk", "make_train", "seed_keys"):
            assert callable(getattr(module, name, None)), (module.__name__, name)
    driver = (ROOT / "train" / "run" / "driver.py").read_text()
    assert "train.algos.dqn" not in {
        n.module for n in ast.walk(ast.parse(driver)) if isinstance(n, ast.ImportFrom)
    }


def test_the_readme_is_a_user_guide_of_at_most_120_lines():
    readme = (ROOT / "README.md").read_text().splitlines()
    assert len(readme) <= 120, len(readme)
    commands = [line for line in readme[:20] if line.startswith("python3 -m venv")]
    assert len(commands) == 2 and commands[1].endswith("python -m pytest -q"), commands
