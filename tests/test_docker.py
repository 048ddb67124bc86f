"""Structure of docker/Dockerfile and docker/compose.yaml (no Docker engine here: never built).

The compose file is read with PyYAML, the Dockerfile with the small line parser below; each
checker returns a list of problems, so the same checkers are also run on broken examples to show
that they can fail.
"""

from __future__ import annotations

import shlex
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

yaml = pytest.importorskip("yaml")

ROOT = Path(__file__).resolve().parents[1]
DOCKERFILE = ROOT / "docker" / "Dockerfile"
COMPOSE = ROOT / "docker" / "compose.yaml"
BIN = Path(sys.executable).parent

DOCKERFILE_KEYWORDS = {
    "ADD", "ARG", "CMD", "COPY", "ENTRYPOINT", "ENV", "EXPOSE", "FROM", "HEALTHCHECK", "LABEL",
    "MAINTAINER", "ONBUILD", "RUN", "SHELL", "STOPSIGNAL", "USER", "VOLUME", "WORKDIR",
}  # fmt: skip
DEFAULT_SERVICES = {"plant", "fc", "gcs"}
HITL_DEVICE = "/dev/ttyACM0"


# ------------------------------------------------------------------------------ Dockerfile


def parse_dockerfile(text: str) -> list[tuple[str, str]]:
    """(KEYWORD, arguments) per instruction; comments dropped, ``\\`` continuations joined."""
    out: list[tuple[str, str]] = []
    pending = ""
    for raw in text.splitlines():
        line = raw.strip()
        if not pending and (not line or line.startswith("#")):
            continue
        if pending and line.startswith("#"):  # a comment inside a continued instruction
            continue
        if line.endswith("\\"):
            pending += line[:-1].rstrip() + " "
            continue
        line = pending + line
        pending = ""
        keyword, _, args = line.partition(" ")
        out.append((keyword, args.strip()))
    if pending:
        keyword, _, args = pending.strip().partition(" ")
        out.append((keyword, args.strip()))
    return out


def env_values(instructions: list[tuple[str, str]]) -> dict[str, str]:
    """Every ENV variable set (``ENV A=1 B=2`` form, and the legacy ``ENV A 1``)."""
    env: dict[str, str] = {}
    for kw, args in instructions:
        if kw != "ENV":
            continue
        words = shlex.split(args)
        if words and "=" not in words[0]:
            env[words[0]] = " ".join(words[1:])
            continue
        for word in words:
            key, _, value = word.partition("=")
            env[key] = value
    return env


def exposed(instructions: list[tuple[str, str]]) -> set[str]:
    """EXPOSEd ports as ``port/proto`` (tcp when no protocol is named)."""
    ports = set()
    for kw, args in instructions:
        if kw == "EXPOSE":
            for p in args.split():
                ports.add(p if "/" in p else f"{p}/tcp")
    return ports


def dockerfile_problems(text: str) -> list[str]:
    """What is wrong with a Dockerfile for this project (empty list: nothing)."""
    ins = parse_dockerfile(text)
    problems = [f"not a Dockerfile instruction: {kw!r}" for kw, _ in ins
                if kw not in DOCKERFILE_KEYWORDS]  # fmt: skip
    if not ins or ins[0][0] != "FROM":
        problems.append("the first instruction is not FROM")
    elif ins[0][1].split()[0] != "python:3.11-slim":
        problems.append(f"base image is {ins[0][1]!r}, not python:3.11-slim")
    users = [args.split(":")[0] for kw, args in ins if kw == "USER"]
    if not users:
        problems.append("no USER: the container would run as root")
    elif users[-1] in ("root", "0"):
        problems.append(f"the last USER is {users[-1]!r}")
    last_user = max(i for i, (kw, _) in enumerate(ins) if kw == "USER") if users else None
    for i, (kw, _) in enumerate(ins):
        if kw in ("CMD", "ENTRYPOINT") and (last_user is None or i < last_user):
            problems.append(f"{kw} before the last USER")
    if env_values(ins).get("MAVLINK20") != "1":
        problems.append("ENV MAVLINK20=1 missing")
    for port in ("4560/tcp", "14550/udp", "14540/udp"):
        if port not in exposed(ins):
            problems.append(f"EXPOSE lacks {port}")
    if not any(kw == "RUN" and "pip install" in args for kw, args in ins):
        problems.append("no RUN pip install")
    for kw, args in ins:
        if kw in ("ENV", "ARG") and any(
            s in args.upper() for s in ("PASSWORD", "TOKEN", "SECRET", "API_KEY")
        ):
            problems.append(f"{kw} looks like a secret: {args}")
    return problems


@pytest.fixture(scope="module")
def dockerfile() -> list[tuple[str, str]]:
    return parse_dockerfile(DOCKERFILE.read_text())


@pytest.fixture(scope="module")
def scripts() -> dict[str, str]:
    return tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["scripts"]


def test_dockerfile_has_no_problems():
    assert dockerfile_problems(DOCKERFILE.read_text()) == []


def test_dockerfile_values(dockerfile):
    assert dockerfile[0] == ("FROM", "python:3.11-slim")
    users = [args for kw, args in dockerfile if kw == "USER"]
    assert users == ["saucer"]
    assert exposed(dockerfile) == {"4560/tcp", "14550/udp", "14540/udp"}
    assert env_values(dockerfile)["MAVLINK20"] == "1"


def test_dockerfile_copies_existing_sources(dockerfile):
    """COPY sources are relative to the build context, the repository root (compose.yaml)."""
    copies = [shlex.split(args) for kw, args in dockerfile if kw == "COPY"]
    assert copies, "no COPY"
    sources = {s.rstrip("/") for words in copies for s in words[:-1] if not s.startswith("--")}
    assert {"pyproject.toml", "README.md", "plant", "controller", "hil",
            "ground_station"} <= sources  # fmt: skip
    for src in sources:
        assert (ROOT / src).exists(), f"COPY source {src} missing from the repository"


def test_dockerfile_runs_only_existing_scripts(dockerfile, scripts):
    """Console scripts the build runs (hil-design) exist in pyproject.toml."""
    run_words = [w for kw, args in dockerfile if kw == "RUN" for w in shlex.split(args)]
    used = {w for w in run_words if w.startswith("hil-")}
    assert used, "expected the build to run hil-design"
    assert used <= set(scripts)


def test_dockerfile_parser_joins_continuations():
    ins = parse_dockerfile("FROM a\n# c\nENV A=1 \\\n    B=2\nRUN x \\\n  # inner\n  && y\n")
    assert ins == [("FROM", "a"), ("ENV", "A=1 B=2"), ("RUN", "x && y")]


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("RUN echo\nFROM python:3.11-slim\n", "the first instruction is not FROM"),
        ("FROM python:3.12\n", "base image is 'python:3.12', not python:3.11-slim"),
        ("FROM python:3.11-slim\nUSER root\n", "the last USER is 'root'"),
        ("FROM python:3.11-slim\n", "no USER: the container would run as root"),
        ("FROM python:3.11-slim\nCOPIE . .\n", "not a Dockerfile instruction: 'COPIE'"),
        ("FROM python:3.11-slim\nEXPOSE 14550/udp\n", "EXPOSE lacks 4560/tcp"),
        ("FROM python:3.11-slim\nENV MAVLINK20=0\n", "ENV MAVLINK20=1 missing"),
        ("FROM python:3.11-slim\nCMD x\nUSER u\n", "CMD before the last USER"),
        (
            "FROM python:3.11-slim\nENV GITHUB_TOKEN=abc\n",
            "ENV looks like a secret: GITHUB_TOKEN=abc",
        ),
    ],
)
def test_dockerfile_checker_catches(text, expected):
    assert expected in dockerfile_problems(text)


# ------------------------------------------------------------------------------ compose


def command_words(service: dict) -> list[str]:
    cmd = service.get("command", [])
    return shlex.split(cmd) if isinstance(cmd, str) else [str(w) for w in cmd]


def option(words: list[str], name: str) -> list[str]:
    """Values given to ``--name`` (repeatable options give several)."""
    return [words[i + 1] for i, w in enumerate(words[:-1]) if w == name]


def published(service: dict) -> list[tuple[str, str, str]]:
    """(host ip, host port, container port/proto) of each published port."""
    out = []
    for p in service.get("ports", []):
        if isinstance(p, dict):  # long syntax
            proto = p.get("protocol", "tcp")
            out.append((p.get("host_ip", ""), str(p.get("published", "")),
                        f"{p['target']}/{proto}"))  # fmt: skip
            continue
        spec, _, proto = str(p).partition("/")
        parts = spec.split(":")
        ip = parts[0] if len(parts) == 3 else ""
        out.append((ip, parts[-2] if len(parts) > 1 else "", f"{parts[-1]}/{proto or 'tcp'}"))
    return out


def compose_problems(doc: dict, scripts: dict[str, str]) -> list[str]:
    """What is wrong with a compose file for this project (empty list: nothing)."""
    problems = []
    services = doc.get("services", {})
    default = {n for n, s in services.items() if not s.get("profiles")}
    if default != DEFAULT_SERVICES:
        problems.append(f"default services are {sorted(default)}")
    for name, s in services.items():
        words = command_words(s)
        if not words or words[0] not in scripts:
            problems.append(f"{name}: command {words[:1]} is not a console script")
        for ip, _, target in published(s):
            if ip != "127.0.0.1":
                problems.append(f"{name}: port {target} published on {ip or 'all interfaces'}")
        nets = s.get("networks", [])
        if list(nets) != ["hil"]:
            problems.append(f"{name}: networks {list(nets)}, expected the one network 'hil'")
    if "hil" not in doc.get("networks", {}):
        problems.append("network 'hil' not declared")
    hitl = {n: s for n, s in services.items() if "hitl" in s.get("profiles", [])}
    if not hitl:
        problems.append("no service in the hitl profile")
    for name, s in hitl.items():
        if f"{HITL_DEVICE}:{HITL_DEVICE}" not in s.get("devices", []):
            problems.append(f"{name}: no device {HITL_DEVICE}")
        if command_words(s)[:1] == ["hil-fc"]:
            problems.append(f"{name}: the hitl profile runs hil-fc")
    fc = services.get("fc", {})
    if "hitl" in fc.get("profiles", []):
        problems.append("fc is in the hitl profile")
    return problems


@pytest.fixture(scope="module")
def compose() -> dict:
    return yaml.safe_load(COMPOSE.read_text())


def test_compose_has_no_problems(compose, scripts):
    assert compose_problems(compose, scripts) == []


def test_compose_services_and_commands(compose):
    s = compose["services"]
    assert set(s) == DEFAULT_SERVICES | {"plant-hitl"}
    plant, fc, gcs = (command_words(s[n]) for n in ("plant", "fc", "gcs"))
    assert plant[0] == "hil-plant" and "--realtime" in plant
    assert option(plant, "--link") == ["tcpin:0.0.0.0:4560"]  # 0.0.0.0 inside a container
    assert fc[0] == "hil-fc"
    assert option(fc, "--sim") == ["tcp:plant:4560"]
    assert "udpout:gcs:14550" in option(fc, "--gcs")
    assert gcs[:2] == ["hil-gcs", "monitor"]
    assert option(gcs, "--connect") == ["udpin:0.0.0.0:14550"]
    assert option(gcs, "--out") == ["/runs"]


def test_compose_hostnames_are_services(compose):
    """The hosts fc connects to are service names on the shared network."""
    fc = command_words(compose["services"]["fc"])
    hosts = {url.split(":")[1] for url in option(fc, "--sim") + option(fc, "--gcs")}
    assert hosts == {"plant", "gcs"}


def test_compose_runs_volume(compose):
    gcs = compose["services"]["gcs"]
    assert "runs:/runs" in gcs["volumes"]
    assert "runs" in compose["volumes"]


def test_compose_ports(compose):
    s = compose["services"]
    assert published(s["plant"]) == [("127.0.0.1", "4560", "4560/tcp")]
    assert ("127.0.0.1", "14550", "14550/udp") in published(s["gcs"])
    assert published(s["fc"]) == [] and published(s["plant-hitl"]) == []
    targets = {t for svc in s.values() for _, _, t in published(svc)}
    assert targets <= exposed(parse_dockerfile(DOCKERFILE.read_text()))


def test_compose_hitl_profile(compose):
    s = compose["services"]
    hitl = {n for n, svc in s.items() if "hitl" in svc.get("profiles", [])}
    assert hitl == {"plant-hitl"}
    svc = s["plant-hitl"]
    words = command_words(svc)
    assert words[0] == "hil-plant" and "--realtime" in words
    assert option(words, "--link") == [HITL_DEVICE]
    assert option(words, "--baud") == ["921600"]
    assert svc["devices"] == [f"{HITL_DEVICE}:{HITL_DEVICE}"]
    assert not any(command_words(x)[:1] == ["hil-fc"] for x in s.values()
                   if "hitl" in x.get("profiles", []))  # fmt: skip
    assert "profiles" not in s["fc"]


def test_compose_build_points_at_the_dockerfile(compose):
    for name, svc in compose["services"].items():
        build = svc["build"]
        context = (COMPOSE.parent / build["context"]).resolve()
        assert context == ROOT, name
        assert (context / build["dockerfile"]).resolve() == DOCKERFILE, name


@pytest.mark.parametrize("service", ["plant", "fc", "gcs", "plant-hitl"])
def test_compose_options_exist(compose, service):
    """Every ``--option`` of a service's command is listed by that command's ``--help``."""
    words = command_words(compose["services"][service])
    exe = BIN / words[0]
    if not exe.exists():
        pytest.skip(f"{exe} not installed")
    sub = [words[1]] if words[0] == "hil-gcs" else []
    helptext = subprocess.run(
        [str(exe), *sub, "--help"], capture_output=True, text=True, timeout=120, check=True
    ).stdout
    for w in words[1:]:
        if w.startswith("--"):
            assert w in helptext, f"{words[0]} has no option {w}"


def test_compose_checker_catches(scripts):
    bad = yaml.safe_load(COMPOSE.read_text())
    s = bad["services"]
    s["plant"]["ports"] = ["4560:4560"]
    s["gcs"]["command"] = ["hil-ground", "monitor"]
    s["plant-hitl"]["devices"] = []
    s["fc"]["profiles"] = ["hitl"]
    problems = compose_problems(bad, scripts)
    assert "plant: port 4560/tcp published on all interfaces" in problems
    assert "gcs: command ['hil-ground'] is not a console script" in problems
    assert "plant-hitl: no device /dev/ttyACM0" in problems
    assert "fc: the hitl profile runs hil-fc" in problems
    assert "fc is in the hitl profile" in problems
    assert "default services are ['gcs', 'plant']" in problems


# ------------------------------------------------------------------------------ docs

REFERENCE = ROOT / "docs" / "reference.md"
HELP_COMMANDS = [
    ["hil-plant"],
    ["hil-fc"],
    ["hil-sim"],
    ["hil-design"],
    ["hil-gcs", "monitor"],
    ["hil-gcs", "replay"],
    ["hil-gcs", "report"],
    ["hil-gcs", "takeoff"],
    ["hil-gcs", "land"],
]


def reference_section(text: str, command: str) -> str:
    """The text under the heading ``## command`` or ``### command``, up to the next heading."""
    lines = text.splitlines()
    for i, line in enumerate(lines):
        if line.lstrip("#").strip() == command and line.startswith("#"):
            end = next((j for j in range(i + 1, len(lines)) if lines[j].startswith("#")),
                       len(lines))  # fmt: skip
            return "\n".join(lines[i + 1 : end])
    return ""


def test_reference_section_finder():
    text = "# Top\n## hil-a\n--x\n## hil-b\n--y\n"
    assert reference_section(text, "hil-a") == "--x"
    assert reference_section(text, "hil-b") == "--y"
    assert reference_section(text, "hil-c") == ""


def test_docker_readme_says_not_built():
    text = (ROOT / "docker" / "README.md").read_text()
    assert "**Not built.**" in text


@pytest.mark.parametrize("command", HELP_COMMANDS, ids=" ".join)
def test_reference_lists_current_options(command):
    """docs/reference.md lists every option the command's --help prints now (regenerate the
    page from --help when this fails)."""
    exe = BIN / command[0]
    if not exe.exists() or not REFERENCE.exists():
        pytest.skip("command or docs/reference.md missing")
    helptext = subprocess.run(
        [str(exe), *command[1:], "--help"],
        capture_output=True,
        text=True,
        timeout=120,
        check=True,
    ).stdout
    options = {w.strip("[],") for w in helptext.split() if w.startswith(("--", "[--"))}
    options = {o.split("=")[0] for o in options if o.startswith("--") and len(o) > 2}
    assert options, helptext
    section = reference_section(REFERENCE.read_text(), " ".join(command))
    assert section, f"no section for {' '.join(command)} in docs/reference.md"
    missing = sorted(o for o in options if o not in section)
    assert missing == [], f"{' '.join(command)}: options not in docs/reference.md: {missing}"
