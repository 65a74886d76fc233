"""docker-compose.yml and the Dockerfiles, checked statically (no Docker engine runs here):
compose runs exactly the processes the local launcher runs, with the same configuration keys."""

from __future__ import annotations

import re
import tomllib
from pathlib import Path

import pytest
import yaml

REPO = Path(__file__).resolve().parents[1]
SPEC = tomllib.loads((REPO / "deploy" / "services.toml").read_text())
COMPOSE = yaml.safe_load((REPO / "docker-compose.yml").read_text())
SERVICES = SPEC["services"]


def _console_scripts(package_dir: Path) -> set[str]:
    return set(tomllib.loads((package_dir / "pyproject.toml").read_text())["project"].get("scripts", {}))


def test_compose_has_exactly_the_launchers_services():
    compose_services = {n for n, s in COMPOSE["services"].items() if n != "router" and "profiles" not in s}
    assert compose_services == set(SERVICES)


@pytest.mark.parametrize("name", sorted(SERVICES))
def test_same_command_and_configuration_keys(name):
    svc = COMPOSE["services"][name]
    assert svc["command"] == SERVICES[name]["command"]
    env = svc["environment"]
    assert env["RNDF_ZENOH_CONNECT"].startswith("tcp/router:")
    assert set(SERVICES[name].get("env", {})) <= set(env)
    for key, value in SERVICES[name].get("env", {}).items():
        assert str(env[key]) == str(value), f"{name}: {key} differs between compose and the launcher"
    # every configuration key is a field of the service's config dataclass
    config = (REPO / "services" / name / f"rndf_{name}" / "config.toml").read_text()
    fields = set(re.findall(r"^(\w+)\s*=", config, re.M))
    for key in env:
        if key.startswith(f"RNDF_{name.upper()}_"):
            assert key.removeprefix(f"RNDF_{name.upper()}_").lower() in fields, key


@pytest.mark.parametrize("name", sorted(SERVICES))
def test_health_gated_and_dockerfile_entry_exists(name):
    svc = COMPOSE["services"][name]
    assert svc["depends_on"]["router"]["condition"] == "service_healthy"
    assert "rndf_protocol.health" in " ".join(svc["healthcheck"]["test"])
    dockerfile = REPO / svc["build"]["dockerfile"]
    text = dockerfile.read_text()
    cmd = re.search(r'^CMD \["([^"]+)"', text, re.M).group(1)
    assert cmd in _console_scripts(REPO / "services" / name), f"{dockerfile.name}: CMD {cmd} is no console script"
    assert cmd == svc["command"][0]
    # each image installs only the wire contract and its own service (and torch's CPU wheel)
    copied = set(re.findall(r"^COPY (?!--from)(\S+)", text, re.M))
    assert copied == {"protocol", f"services/{name}"} | ({"deploy/wheels"} if name in ("descriptor", "solver") else set())
    for source in copied:
        assert (REPO / source).is_dir()
    assert re.search(r"^USER rndf$", text, re.M), f"{dockerfile.name}: the service runs as root"
    assert re.search(r"^ARG BASE=python:3.11-slim$", text, re.M) and "FROM ${BASE}" in text


def _packages() -> dict[str, tuple[Path, list[str]]]:
    """Every rndf distribution in the repo: name -> (its folder, the rndf distributions it needs)."""
    out = {}
    for pyproject in REPO.glob("**/pyproject.toml"):
        if ".venv" in pyproject.parts or pyproject.parent == REPO:
            continue
        project = tomllib.loads(pyproject.read_text())["project"]
        needs = [re.split(r"[<>=~ \[]", dep)[0] for dep in project.get("dependencies", [])]
        out[project["name"]] = (pyproject.parent.relative_to(REPO), [d for d in needs if d.startswith("rndf-")])
    return out


@pytest.mark.parametrize("name", sorted(SERVICES))
def test_each_image_copies_every_rndf_package_its_service_needs(name):
    """An image's pip install sees only the folders its Dockerfile copies: every rndf package the
    service needs, directly or through another, must be one of them (the public index has none)."""
    packages = _packages()
    needed, todo = set(), [f"rndf-{name}"]
    while todo:
        package = todo.pop()
        assert package in packages, f"{package} is no package of this repo"
        if package not in needed:
            needed.add(package)
            todo += packages[package][1]
    copied = set(re.findall(r"^COPY (?!--from)(\S+)", (REPO / COMPOSE["services"][name]["build"]["dockerfile"]).read_text(), re.M))
    missing = {package for package in needed if str(packages[package][0]) not in copied}
    assert not missing, f"{name}'s image does not copy {sorted(missing)}"
    assert "rndf-client" not in needed and "rndf-harness" not in needed, "a service needs no client-side package"


def test_torch_only_where_needed():
    for name in SERVICES:
        deps = " ".join(tomllib.loads((REPO / "services" / name / "pyproject.toml").read_text())["project"]["dependencies"])
        assert ("torch" in deps) == (name in ("descriptor", "solver")), name


def test_descriptor_scales_and_has_a_gpu_variant():
    descriptor = COMPOSE["services"]["descriptor"]
    assert "container_name" not in descriptor and "ports" not in descriptor  # --scale descriptor=N works
    gpu = COMPOSE["services"]["descriptor-gpu"]
    assert gpu["environment"]["RNDF_DESCRIPTOR_DEVICE"] == "cuda"
    devices = gpu["deploy"]["resources"]["reservations"]["devices"]
    assert devices[0]["capabilities"] == ["gpu"]


def test_router_is_rndfs_own_image_with_zenohds_arguments():
    """The router image is built from the repo (no registry needed) and takes zenohd's `-c`, so
    RNDF_ROUTER_IMAGE=eclipse/zenoh:... runs the official one with the same command."""
    router = COMPOSE["services"]["router"]
    assert router["image"] == "${RNDF_ROUTER_IMAGE:-rndf/router:0.1.0}"
    assert router["build"]["dockerfile"] == "deploy/docker/router.Dockerfile" and router["command"][0] == "-c"
    mounted = router["volumes"][0].split(":")[0]
    assert 'mode: "router"' in (REPO / mounted).read_text()
    from rndf_protocol.router import main

    with pytest.raises(SystemExit) as done:  # parses zenohd's -c, then --help ends it (an unknown option: exit 2)
        main(["-c", str(REPO / mounted), "--help"])
    assert done.value.code == 0


def test_torch_is_the_same_pin_as_setup_and_cpu_by_default():
    pin = re.search(r"torch==([\d.]+)", (REPO / "scripts" / "setup.sh").read_text()).group(1)
    for name in ("descriptor", "solver"):
        text = (REPO / "deploy" / "docker" / f"{name}.Dockerfile").read_text()
        assert f"'torch=={pin}+cpu'" in text and "ARG TORCH=cpu" in text, name
    assert COMPOSE["services"]["descriptor-gpu"]["build"]["args"]["TORCH"] == "cuda"


def test_secure_variant_logs_every_process_in_with_its_own_user():
    secure = yaml.safe_load((REPO / "docker-compose.secure.yml").read_text())
    assert "/etc/zenoh/secure/router.json5" in secure["services"]["router"]["command"]
    credentials = dict(line.split(":", 1) for line in (REPO / "deploy" / "zenoh" / "secure" / "credentials.txt").read_text().split())
    for name in COMPOSE["services"]:
        if name == "router":
            continue
        env = secure["services"][name]["environment"]
        user = env["RNDF_ZENOH_USER"]
        assert user == name.removesuffix("-gpu") and user in credentials, name
        (secret,) = secure["services"][name]["secrets"]
        password = (REPO / secure["secrets"][secret]["file"]).read_text().strip()
        assert password == credentials[user], f"{name}: its secret is not its password in credentials.txt"
        assert env["RNDF_ZENOH_PASSWORD_FILE"] == f"/run/secrets/{secret}"


# modules whose declared distribution the environment cannot name: open3d's CPU build (the
# full build may be what is installed here), pinocchio (installed through cmeel by `pin`)
MODULE_DISTRIBUTIONS = {"open3d": {"open3d-cpu"}, "pinocchio": {"pin"}}


@pytest.mark.parametrize("name", sorted(SERVICES))
def test_every_library_a_service_imports_is_one_it_declares(name):
    """An image installs exactly what the service's package declares (and the protocol's): a
    library imported but declared only by another package (scipy, once, by the protocol) is
    missing from the image and the service dies at start."""
    import ast
    import sys
    from importlib.metadata import packages_distributions

    dist_of = packages_distributions()
    project = tomllib.loads((REPO / "services" / name / "pyproject.toml").read_text())["project"]
    protocol = tomllib.loads((REPO / "protocol" / "pyproject.toml").read_text())["project"]
    declared = {re.split(r"[<>=~ \[;]", d)[0].lower() for d in project["dependencies"] + protocol["dependencies"]}
    missing = set()
    for source in (REPO / "services" / name / f"rndf_{name}").rglob("*.py"):
        for node in ast.walk(ast.parse(source.read_text())):
            modules = (
                [a.name for a in node.names]
                if isinstance(node, ast.Import)
                else [node.module]
                if isinstance(node, ast.ImportFrom) and node.level == 0
                else []
            )
            for module in modules:
                top = module.split(".")[0]
                if top in sys.stdlib_module_names or top.startswith("rndf_"):
                    continue
                dists = {d.lower() for d in dist_of.get(top, [top])} | MODULE_DISTRIBUTIONS.get(top, set())
                if not dists & declared:
                    missing.add(f"{top} ({source.name})")
    assert not missing, f"services/{name} imports what its pyproject does not declare: {sorted(missing)}"
