"""The repository's documentation matches the repository: every method config has a card that
states each of its keys with the value the config holds, the backbone page's values are those a
paper-budget run composes, every `docs/...` path cited anywhere exists, and the README's copies of
the study's tables are the ones the report wrote."""

from __future__ import annotations

import os
import re
from pathlib import Path
from typing import Any

import pytest
from omegaconf import OmegaConf

from phbench.report import readme
from tests.helpers import METHODS, REPO, compose_config

DOCS = REPO / "docs"
# A row of a card's configuration table: | `dotted.key` | `value` | ...
ROW = re.compile(r"^\|\s*`([A-Za-z_][\w.]*)`\s*\|\s*`([^`]*)`\s*\|", re.MULTILINE)
CITED = re.compile(r"(?<![\w/.-])docs/[\w./-]*\w")
LINK = re.compile(r"\]\(([^)#\s]+)(?:#[^)]*)?\)")
SKIPPED_DIRS = {".git", ".venv", "__pycache__", ".pytest_cache", ".benchmarks", ".ruff_cache"}
TEXT_SUFFIXES = {".py", ".md", ".yaml", ".yml", ".toml", ".cfg", ".txt", ".tex", ""}


def flat_config(node: Any, prefix: str = "") -> dict[str, Any]:
    """Dotted key -> leaf value of a (resolved) config mapping; lists are leaves."""
    flat: dict[str, Any] = {}
    for key, value in node.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            flat |= flat_config(value, f"{name}.")
        else:
            flat[name] = value
    return flat


def parse_value(text: str) -> Any:
    """A table cell's value read the way the config loader reads YAML (5.0e-4, 10_000, [2, 3])."""
    return OmegaConf.to_container(OmegaConf.create(f"value: {text}"))["value"]


def same(card: Any, config: Any) -> bool:
    if isinstance(config, bool) or isinstance(card, bool):
        return card is config
    if isinstance(config, int | float) and isinstance(card, int | float):
        return card == pytest.approx(config, rel=1e-12, abs=0.0)
    return card == config


def card_rows(path: Path) -> dict[str, str]:
    rows: dict[str, str] = {}
    for key, value in ROW.findall(path.read_text(encoding="utf-8")):
        assert key not in rows, f"{path.relative_to(REPO)}: key `{key}` appears in two rows"
        rows[key] = value
    return rows


def method_config(method: str) -> dict[str, Any]:
    """configs/method/<id>.yaml with its defaults chain, as a run composes it."""
    cfg = compose_config(f"method={method}")
    return flat_config(OmegaConf.to_container(cfg.method, resolve=True))


@pytest.mark.parametrize("method", METHODS)
def test_every_method_config_has_a_card_naming_each_key_with_its_value(method: str) -> None:
    card = DOCS / "methods" / f"{method}.md"
    assert card.exists(), f"configs/method/{method}.yaml has no card docs/methods/{method}.md"
    rows = card_rows(card)
    config = method_config(method)
    problems = []
    for key, value in sorted(config.items()):
        if key not in rows:
            problems.append(f"does not name `{key}` (the config holds {value!r})")
        elif not same(parse_value(rows[key]), value):
            problems.append(f"`{key}`: the card says {rows[key]!r}, the config holds {value!r}")
    for key in sorted(set(rows) - set(config)):
        problems.append(f"names `{key}`, which configs/method/{method}.yaml does not have")
    assert not problems, f"docs/methods/{method}.md: " + "; ".join(problems)


def test_backbone_page_states_the_paper_budget_values() -> None:
    config = flat_config(OmegaConf.to_container(compose_config("budget=paper"), resolve=True))
    rows = card_rows(DOCS / "backbone.md")
    assert len(rows) > 30, "docs/backbone.md lost its table of values"
    problems = [
        f"`{key}`: the page says {text!r}, a paper run composes {config.get(key, '<unset>')!r}"
        for key, text in sorted(rows.items())
        if key not in config or not same(parse_value(text), config[key])
    ]
    assert not problems, "docs/backbone.md: " + "; ".join(problems)


def repository_text_files() -> list[Path]:
    """Source, config and document files of the checkout (run folders, caches, the venv and
    git's own files left out)."""
    files = []
    for folder, subfolders, names in os.walk(REPO):
        here = Path(folder)
        subfolders[:] = [
            name
            for name in subfolders
            if name not in SKIPPED_DIRS
            and not name.endswith(".egg-info")
            and here / name != REPO / "results" / "runs"
        ]
        files += [here / name for name in names if Path(name).suffix in TEXT_SUFFIXES]
    return files


def test_every_cited_docs_path_exists() -> None:
    missing = []
    for path in repository_text_files():
        text = path.read_text(encoding="utf-8", errors="replace")
        for cited in CITED.findall(text):
            if not (REPO / cited).exists():
                missing.append(f"{path.relative_to(REPO)} cites {cited}")
        if path.suffix == ".md":  # relative markdown links, from the file's folder
            for target in LINK.findall(text):
                if "://" not in target and not (path.parent / target).exists():
                    missing.append(f"{path.relative_to(REPO)} links {target}")
    assert not missing, "; ".join(missing)


def test_the_worked_example_of_a_new_method_trains(tmp_path: Path, monkeypatch) -> None:
    """docs/architecture.md §5's method file and config, as printed, build an agent whose one
    update trains its projector through the new loss."""
    import torch
    from omegaconf import open_dict

    from phbench.build import instantiate_agent
    from phbench.config_schema import config_problems
    from tests.helpers import sequence_batch, without_trainer

    text = (DOCS / "architecture.md").read_text(encoding="utf-8")
    section = text.split("## §5")[1].split("## §6")[0]
    (code,) = re.findall(r"```python\n(.*?)```", section, re.DOTALL)
    (config,) = re.findall(r"```yaml\n(.*?)```", section, re.DOTALL)
    (tmp_path / "dreamer_cosine.py").write_text(code)
    monkeypatch.syspath_prepend(str(tmp_path))
    node = OmegaConf.create(config.replace("baselines.dreamer_cosine", "dreamer_cosine"))
    cfg = compose_config("method=r2dreamer", "model=tiny")
    with open_dict(cfg):
        cfg.method = node
    assert config_problems(cfg) == []  # its own key is declared by its CONFIG_RULES
    with open_dict(cfg):
        cfg.method.projector_bias = "yes"
    assert config_problems(cfg) == ["method.projector_bias=yes (valid: true or false)"]
    with open_dict(cfg):
        cfg.method.projector_bias = False
    torch.manual_seed(0)
    agent = without_trainer(instantiate_agent(cfg, (3, 64, 64), 6, budget_frames=0))
    before = agent.projector.weight.detach().clone()
    losses = {}
    agent.log_metrics = lambda named, metrics: losses.update(named)
    agent.training_step(sequence_batch(agent), 0)
    assert 0.0 <= float(losses["cosine"]) <= 2.0  # a mean cosine distance
    assert not torch.equal(agent.projector.weight, before)


# The design notes the project was specified with are not part of the repository; what they
# held is in docs/. The pattern is assembled so that this file does not cite them itself.
NOT_IN_REPOSITORY = re.compile(
    r"(?<![\w/.-])(?:" + "|".join(("methods", "design", "style")) + r")\.md"
)


def test_nothing_cites_documents_outside_the_repository() -> None:
    cited = [
        f"{path.relative_to(REPO)}:{number}"
        for path in repository_text_files()
        for number, line in enumerate(
            path.read_text(encoding="utf-8", errors="replace").splitlines(), 1
        )
        if NOT_IN_REPOSITORY.search(line)
    ]
    assert not cited, "cites a document users do not have (cite docs/ instead): " + ", ".join(cited)


# The study's table the README shows (one row per method; it links the full tables).
README_TABLES = ("summary",)


def test_the_readmes_tables_are_the_committed_tables() -> None:
    """The README shows the study's tables as the report last wrote them, not hand copies that
    fall behind the committed scores (`make tables-from-records` refreshes them)."""
    text = (REPO / "README.md").read_text()
    shown = [block.source for block in readme.blocks(text.splitlines())]
    for name in README_TABLES:
        assert f"results/tables/cpu_study/cpu/{name}.md" in shown, f"README shows no {name}"
    outdated = readme.stale(text, REPO)
    assert not outdated, f"stale: {', '.join(outdated)}; run python reproduce/readme_tables.py"
