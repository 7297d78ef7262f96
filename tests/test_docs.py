"""The documentation cannot go stale: every command in README.md and docs/*.md is checked against the code.

For each command line in a code block (and each inline code span that is a command) of ``python train.py``,
``python evaluate.py``, ``python -m prjax.<tool>`` or a ``prjax-<tool>`` console script:

* every ``--flag`` is one that the command's argparse parser accepts (the parser is
  ``prjax.tools.<tool>.build_parser()``, found by name, so a new tool is checked as soon as it exists; a
  documented tool without one is a failure naming it), and a value of a flag with ``choices`` is one of them;
* every ``--config.a.b=value`` is a field of the config schema of that command's config (the ``--config``
  file it names, else train.py's default; for commands that load a checkpoint, the inference fields the
  checkpoint lets them override), and its value parses as that field's type;
* every config file and repository path it names exists (``configs/...``, ``pretrained/...``, scripts).

Every relative link and ``#anchor`` of those files resolves (GitHub's heading-anchor rules), and every
``PRJAX_*`` environment variable they name is read somewhere in prjax/. Line
continuations (``\\``), comments (``#``) and placeholders (``...``, ``[optional args]``, UPPER-CASE values,
``<name>``) are handled. The checker is tested on small bad snippets too (a renamed flag fails).
"""
from __future__ import annotations

import argparse
import copy
import dataclasses
import functools
import importlib
import pathlib
import re
import shlex
import subprocess
import tomllib

import pytest

from prjax.checkpoint.schema import COMPATIBLE_MODEL_FIELDS
from prjax.config import apply_overrides, base_config, check_inference_overrides, field_names, load_config_file
from prjax.errors import PRJaxError

REPO = pathlib.Path(__file__).resolve().parents[1]
DEFAULT_TRAIN_CONFIG = "configs/synthetic_tiny.py"
SCRIPTS = {"train.py": "train", "evaluate.py": "evaluate"}    # python <script> -> prjax.tools.<name>
NOT_PRJAX_FLAGS = ("--xla_",)          # XLA's flags (XLA_FLAGS), documented inline beside prjax's
PLACEHOLDER = re.compile(r"^(\.\.\.|…)$|<[^>]*>|^[A-Z][A-Z0-9_]*$|\.\.\.")


def doc_files(root: pathlib.Path = REPO) -> list[pathlib.Path]:
    return [root / "README.md", *sorted((root / "docs").glob("*.md"))]


# ============================================================================ markdown
@dataclasses.dataclass
class Doc:
    path: pathlib.Path
    blocks: list[tuple[str, int, list[str]]]      # (language, first line number, lines)
    prose: list[tuple[int, str]]                  # lines outside code blocks


def parse_markdown(text: str, path: pathlib.Path) -> Doc:
    blocks, prose, fence, lang, start, body = [], [], None, "", 0, []
    for n, line in enumerate(text.splitlines(), 1):
        m = re.match(r"^\s*(```+|~~~+)\s*([\w+-]*)", line)
        if fence is None and m:
            fence, lang, start, body = m.group(1), m.group(2), n + 1, []
        elif fence is not None and line.strip().startswith(fence):
            blocks.append((lang, start, body))
            fence = None
        elif fence is not None:
            body.append(line)
        else:
            prose.append((n, line))
    return Doc(path, blocks, prose)


def github_anchor(heading: str) -> str:
    """GitHub's anchor of a heading's text: markup dropped, lower case, punctuation removed, spaces -> '-'."""
    text = re.sub(r"!?\[([^\]]*)\]\([^)]*\)", r"\1", heading)     # links -> their text
    text = re.sub(r"[`*]|<[^>]+>", "", text).strip().lower()
    text = re.sub(r"[^\w\- ]", "", text)
    return text.replace(" ", "-")


def anchors(doc: Doc) -> set[str]:
    seen: dict[str, int] = {}
    out = set()
    for _, line in doc.prose:
        m = re.match(r"^#{1,6}\s+(.*?)\s*#*\s*$", line)
        if not m:
            continue
        a = github_anchor(m.group(1))
        k = seen.get(a, 0)
        seen[a] = k + 1
        out.add(a if k == 0 else f"{a}-{k}")
    return out


def _without_inline_code(line: str) -> str:
    return re.sub(r"`[^`]*`", "", line)


def check_links(doc: Doc, read=None) -> list[str]:
    """Problems with the relative links and anchors of ``doc`` (http(s) and mailto links are not fetched)."""
    read = read or (lambda p: parse_markdown(p.read_text(), p))
    problems = []
    for n, line in doc.prose:
        for target in re.findall(r"!?\[[^\]]*\]\(\s*<?([^)\s>]+)>?(?:\s+\"[^\"]*\")?\s*\)", _without_inline_code(line)):
            if re.match(r"^[a-z][a-z0-9+.-]*:", target):
                continue
            file, _, anchor = target.partition("#")
            dest = (doc.path.parent / file).resolve() if file else doc.path
            where = f"{doc.path.name}:{n}: link {target!r}"
            if file and not dest.exists():
                problems.append(f"{where}: {file} does not exist")
            elif anchor and dest.suffix == ".md" and anchor not in anchors(read(dest) if file else doc):
                problems.append(f"{where}: no heading with the anchor #{anchor} in {dest.name}")
    return problems


# ============================================================================ commands
@dataclasses.dataclass
class Command:
    where: str
    tool: str | None          # prjax.tools.<tool>; None: a repository script (only its path is checked)
    label: str                # as documented: "python train.py", "prjax-export", ...
    args: list[str]


def logical_lines(lines: list[str]) -> list[tuple[int, str]]:
    """Code-block lines with ``\\`` continuations joined: (index of the first line, text)."""
    out, buf, first = [], "", None
    for i, line in enumerate(lines):
        first = i if first is None else first
        if line.rstrip().endswith("\\"):
            buf += line.rstrip()[:-1] + " "
            continue
        out.append((first, buf + line))
        buf, first = "", None
    if buf:
        out.append((first, buf))
    return out


def tokens(line: str) -> list[str]:
    try:
        return shlex.split(line, comments=True)
    except ValueError:                 # an unbalanced quote in a documented line: split on blanks
        return line.split("#", 1)[0].split()


def _segments(toks: list[str]) -> list[list[str]]:
    out, cur = [], []
    for t in toks:
        if t in ("&&", "||", ";", "|"):
            out.append(cur)
            cur = []
        else:
            cur.append(t)
    return out + [cur]


@functools.cache
def console_scripts(root: pathlib.Path = REPO) -> dict[str, str]:
    scripts = tomllib.loads((root / "pyproject.toml").read_text())["project"].get("scripts", {})
    return {name: target.partition(":")[0] for name, target in scripts.items()}


def find_commands(toks: list[str], where: str) -> list[Command]:
    """The prjax commands of one logical line (several when joined with ``&&``; after ``srun ...`` etc. too)."""
    out = []
    for seg in _segments(toks):
        for i, t in enumerate(seg):
            nxt = seg[i + 1] if i + 1 < len(seg) else ""
            if t in ("python", "python3") and nxt in SCRIPTS:
                out.append(Command(where, SCRIPTS[nxt], f"python {nxt}", seg[i + 2:]))
            elif t in ("python", "python3") and nxt == "-m" and i + 2 < len(seg) and seg[i + 2].startswith("prjax."):
                module = seg[i + 2]
                if is_placeholder(module):          # python -m prjax.<name>
                    break
                name = module.removeprefix("prjax.").removeprefix("tools.")
                out.append(Command(where, name, f"python -m {module}", seg[i + 3:]))
            elif t in ("python", "python3", "bash") and re.match(r"^[\w./-]+\.(py|sh)$", nxt):
                out.append(Command(where, None, f"{t} {nxt}", seg[i + 1:]))
            elif re.match(r"^prjax-[\w-]+$", t) and (i == 0 or seg[i - 1] not in ("pip", "install")):
                module = console_scripts().get(t)
                if module is None:
                    out.append(Command(where, f"<{t}: not a console script in pyproject.toml>", t, []))
                else:
                    out.append(Command(where, module.removeprefix("prjax.tools."), t, seg[i + 1:]))
            else:
                continue
            break
    return out


@functools.cache
def tool_parser(name: str) -> argparse.ArgumentParser | str:
    """prjax.tools.<name>.build_parser(), or the reason there is none."""
    if name.startswith("<"):
        return name[1:-1]
    try:
        mod = importlib.import_module(f"prjax.tools.{name}")
    except ModuleNotFoundError:
        return f"no parser module prjax.tools.{name} (with build_parser())"
    if not hasattr(mod, "build_parser"):
        return f"prjax.tools.{name} has no build_parser()"
    return mod.build_parser()


def _options(p: argparse.ArgumentParser) -> dict[str, argparse.Action]:
    return {s: a for a in p._actions for s in a.option_strings}


def is_placeholder(value: str) -> bool:
    return bool(PLACEHOLDER.search(value))


@functools.cache
def tracked_top_level(root: pathlib.Path = REPO) -> frozenset[str]:
    """The repository's top-level names (from git when it is a checkout): a path starting with one is a repo path."""
    try:
        files = subprocess.run(["git", "-C", str(root), "ls-files"], capture_output=True, text=True,
                               check=True).stdout.split()
        names = {f.split("/")[0] for f in files}
    except (OSError, subprocess.CalledProcessError):
        names = set()
    return frozenset(names or {p.name for p in root.iterdir()})


def check_path(value: str, where: str, root: pathlib.Path = REPO) -> list[str]:
    value = value.strip("'\"")
    if is_placeholder(value) or not re.match(r"^[\w.][\w./-]*$", value) or value.startswith(".."):
        return []
    first = value.split("/")[0]
    if first in tracked_top_level(root) and (first != value or "." in value) and not (root / value).exists():
        return [f"{where}: {value} does not exist in the repository"]
    return []


@functools.cache
def _config(path: str):
    return load_config_file(REPO / path)


def check_override(item: str, config_file: str | None, inference: bool, where: str) -> list[str]:
    """``a.b=value`` of ``--config.a.b=value`` against the schema of the command's config."""
    key, _, value = item.partition("=")
    try:
        cfg = copy.deepcopy(_config(config_file) if config_file else base_config())
    except PRJaxError as e:
        return [f"{where}: {e}"]
    try:
        if inference:
            check_inference_overrides([item], COMPATIBLE_MODEL_FIELDS)
        if is_placeholder(value) or not value:
            if key not in field_names(cfg):
                return [f"{where}: --config.{key} is not a field of the config schema"]
        else:
            apply_overrides(cfg, [item])
    except PRJaxError as e:
        return [f"{where}: --config.{item}: {e}"]
    return []


def check_command(cmd: Command, root: pathlib.Path = REPO) -> list[str]:
    where = f"{cmd.where}: {cmd.label}"
    args = [a.strip("[]") for a in cmd.args]
    args = [a for a in args if a and not is_placeholder(a) or a.startswith("--")]
    problems = [p for a in args for p in check_path(a.partition("=")[2] if a.startswith("--") else a, where, root)]
    if cmd.tool is None:
        return problems + check_path(cmd.label.split()[1], where, root)
    parser = tool_parser(cmd.tool)
    if isinstance(parser, str):
        return problems + [f"{where}: {parser}"]
    options = _options(parser)
    inference = "--checkpoint" in options
    config_file = None if inference else DEFAULT_TRAIN_CONFIG
    overrides, i = [], 0
    while i < len(args):
        a = args[i]
        nxt = args[i + 1] if i + 1 < len(args) else None
        if a.startswith("--config."):
            if "=" not in a and nxt is not None:
                a, i = f"{a}={nxt}", i + 1
            overrides.append(a[len("--config."):])
        elif a.startswith("--"):
            flag, eq, value = a.partition("=")
            action = options.get(flag)
            if action is None:
                problems.append(f"{where}: {flag} is not an option of this command")
            elif action.nargs != 0 and not eq and nxt is not None and not nxt.startswith("--"):
                value, i = nxt, i + 1
            if action is not None and action.choices and value and not is_placeholder(value) \
                    and value not in action.choices:
                problems.append(f"{where}: {flag} {value}: not one of {', '.join(map(str, action.choices))}")
            if flag == "--config" and value:
                problems += check_path(value, where, root)
                config_file = value if (root / value).is_file() else config_file
        i += 1
    for item in overrides:
        problems += check_override(item, config_file, inference, where)
    return problems


def _inline_spans(line: str) -> list[str]:
    return re.findall(r"`([^`\n]+)`", line)


@functools.cache
def all_options() -> frozenset[str]:
    names = {s.removeprefix("prjax.tools.") for s in console_scripts().values()} | set(SCRIPTS.values())
    parsers = [tool_parser(n) for n in names]
    return frozenset(o for p in parsers if not isinstance(p, str) for o in _options(p))


def check_inline_flags(span: str, where: str) -> list[str]:
    """An inline ``--flag ...`` span without its command: the flag is one some command accepts, a
    ``--config.a.b=...`` a field of the schema."""
    problems = []
    for t in tokens(span):
        if t.startswith("--config."):
            key = t[len("--config."):].partition("=")[0].rstrip(":")
            if re.search(r"[*<]|(^|\.)[A-Za-z]($|\.)", key):     # --config.model.*, --config.x=y: a pattern
                continue
            if key not in field_names(base_config()):
                problems.append(f"{where}: `{span}`: --config.{key} is not a field of the config schema")
        elif t.startswith("--") and not t.startswith(NOT_PRJAX_FLAGS) and t.partition("=")[0] not in all_options():
            problems.append(f"{where}: `{span}`: {t.partition('=')[0]} is not an option of any prjax command")
    return problems


def doc_commands(doc: Doc) -> tuple[list[Command], list[str]]:
    """(the commands of ``doc``'s shell code blocks and inline command spans, problems of bare inline flags)."""
    cmds, problems = [], []
    for lang, start, lines in doc.blocks:
        if lang not in ("", "bash", "sh", "shell", "console"):
            continue
        for i, line in logical_lines(lines):
            cmds += find_commands(tokens(line), f"{doc.path.name}:{start + i}")
    for n, line in doc.prose:
        if line.startswith("#"):        # a heading names a tool, it is no command line
            continue
        for span in _inline_spans(line):
            where = f"{doc.path.name}:{n}"
            found = find_commands(tokens(span), where)
            cmds += found
            if not found and span.startswith("--"):
                problems += check_inline_flags(span, where)
    return cmds, problems


@functools.cache
def _library_source(root: pathlib.Path = REPO) -> str:
    return "\n".join(p.read_text() for p in sorted((root / "prjax").rglob("*.py")))


def check_environment_variables(doc: Doc) -> list[str]:
    """Every ``PRJAX_*`` environment variable a page names is read somewhere in prjax/."""
    text = "\n".join([line for _, line in doc.prose] + [line for _, _, lines in doc.blocks for line in lines])
    return [f"{doc.path.name}: the environment variable {v} is not read anywhere in prjax/"
            for v in sorted(set(re.findall(r"\bPRJAX_[A-Z0-9_]*[A-Z0-9]", text))) if v not in _library_source()]


def check_doc(doc: Doc) -> list[str]:
    cmds, problems = doc_commands(doc)
    return (problems + [p for c in cmds for p in check_command(c)] + check_links(doc)
            + check_environment_variables(doc))


# ============================================================================ the tests
def test_every_documented_command_flag_config_field_path_and_link_is_real():
    docs = [parse_markdown(p.read_text(), p) for p in doc_files()]
    problems = [p for d in docs for p in check_doc(d)]
    assert not problems, "stale documentation:\n" + "\n".join(problems)


def test_the_docs_document_commands_at_all():
    """The checker finds the commands it checks (a parsing slip that finds none would pass everything)."""
    cmds = [c for p in doc_files() for c in doc_commands(parse_markdown(p.read_text(), p))[0]]
    labels = {c.label for c in cmds}
    assert {"python train.py", "python evaluate.py", "python -m prjax.predict", "prjax-export"} <= labels
    assert len([c for c in cmds if c.tool]) > 40


def _problems(snippet: str, name: str = "snippet.md") -> list[str]:
    return check_doc(parse_markdown(snippet, REPO / "docs" / name))


@pytest.mark.parametrize("snippet, expected", [
    ("```bash\npython -m prjax.predict --checkpoint indoor --rgb a --sparse b --depth-scale 1000 --out p\n```",
     "--depth-scale is not an option"),
    ("```bash\npython train.py --config configs/nyu.py \\\n  --config.optim.learning_rate=0.1\n```",
     "optim.learning_rate"),
    ("```bash\npython train.py --config configs/nonesuch.py\n```", "configs/nonesuch.py does not exist"),
    ("```bash\npython evaluate.py --checkpoint x --config.model.num_planes=16\n```", "cannot be overridden"),
    ("```bash\npython train.py --config.batch_size=many\n```", "bad value"),
    ("```bash\npython evaluate.py --checkpoint x --which newest\n```", "not one of best, latest"),
    ("```bash\npython -m prjax.nonesuch --x 1\n```", "no parser module prjax.tools.nonesuch"),
    ("```bash\nprjax-nonesuch --x 1\n```", "prjax-nonesuch: not a console script"),
    ("```bash\npython pretrained/nonesuch.py --out d\n```", "pretrained/nonesuch.py does not exist"),
    ("Run `python -m prjax.export --checkpoint indoor --outt x`.", "--outt is not an option"),
    ("Add `--config.model.nonesuch=1` to it.", "model.nonesuch is not a field"),
    ("Add `--nonesuch 3` to it.", "--nonesuch is not an option of any prjax command"),
    ("See [training](nonesuch.md).", "nonesuch.md does not exist"),
    ("See [the design](design.md#no-such-heading).", "no heading with the anchor #no-such-heading"),
    ("# A title\n\nSee [below](#nope).", "no heading with the anchor #nope"),
    ("Set `PRJAX_NONESUCH=1` to see more.", "PRJAX_NONESUCH is not read anywhere"),
])
def test_the_checker_fails_on_a_stale_snippet(snippet, expected):
    problems = _problems(snippet)
    assert any(expected in p for p in problems), problems


def test_the_checker_passes_continuations_comments_placeholders_and_good_anchors():
    snippet = "\n".join([
        "# Fine-tune: `python -m prjax.project` here", "", "## From a recording: `python -m prjax.predict`", "",
        "```bash",
        "python train.py --config configs/finetune_lidar.py --workdir runs/myrig \\",
        "  --config.data.path=myrig --config.data.zoom_range=\"(1,1)\"   # --nonesuch in a comment",
        "python evaluate.py --checkpoint runs/x --which latest ... --config.data.eval_pattern=scanlines "
        "[--height 480 --width 640]",
        "python -m prjax.predict --checkpoint outdoor --rgb R --sparse S --out pred/ "
        "--config.model.inference_scales='()' --config.model.inference_flat_spread=0",
        "pip install -e . && prjax-export --checkpoint indoor --format onnx --out x.onnx",
        "```",
        "See [that](#from-a-recording-python--m-prjaxpredict) and [design](design.md).",
    ])
    assert _problems(snippet.replace("`python -m prjax.project`", "")) == []


def test_a_renamed_flag_fails_the_check_of_the_real_docs(monkeypatch):
    """Rename predict's --depth_scale in its parser: the documentation that uses it is now reported stale."""
    import prjax.tools.predict as predict_tool

    real = predict_tool.build_parser

    def renamed():
        p = real()
        action = _options(p)["--depth_scale"]
        p._option_string_actions.pop("--depth_scale")
        action.option_strings = ["--scale"]
        p._option_string_actions["--scale"] = action
        return p

    tool_parser.cache_clear()
    all_options.cache_clear()
    monkeypatch.setattr(predict_tool, "build_parser", renamed)
    try:
        docs = [parse_markdown(p.read_text(), p) for p in doc_files()]
        problems = [p for d in docs for p in check_doc(d)]
    finally:
        tool_parser.cache_clear()
        all_options.cache_clear()
    assert any("prjax.predict: --depth_scale is not an option" in p for p in problems), problems


@pytest.mark.parametrize("heading, anchor", [
    ("Deploy: ONNX Runtime", "deploy-onnx-runtime"),
    ("From a recording: `python -m prjax.project`", "from-a-recording-python--m-prjaxproject"),
    ("`pretrained/outdoor`: a LiDAR model, 2-6 % ahead", "pretrainedoutdoor-a-lidar-model-2-6--ahead"),
    ("Running on a GPU or TPU, and on several hosts", "running-on-a-gpu-or-tpu-and-on-several-hosts"),
    ("Several processes / hosts (`jax.distributed`)", "several-processes--hosts-jaxdistributed"),
])
def test_github_anchor_rules(heading, anchor):
    assert github_anchor(heading) == anchor


def test_the_readme_set_up_commands_are_the_ones_ci_runs_verbatim():
    """.ci/run runs the README's two set-up commands as they are written there: the same lines, in order."""
    readme = parse_markdown((REPO / "README.md").read_text(), REPO / "README.md")
    documented = [line for _, _, lines in readme.blocks for line in lines if line.startswith("python3 -m venv .venv")]
    ci = [line for line in (REPO / ".ci" / "run").read_text().splitlines() if line.startswith("python3 -m venv .venv")]
    assert len(documented) == 2 and documented == ci
