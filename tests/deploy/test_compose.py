"""compose.yaml against the graph and the CLI: every command parses, every file it names exists,
every service sits on the side graph.yaml gives it."""
from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest
import yaml

from pipescan.cli import build_parser
from pipescan.config import load_service_config
from pipescan.graph import load_graph
from pipescan.runtime import load_service

ROOT = Path(__file__).resolve().parents[2]
COMPOSE = yaml.safe_load((ROOT / "compose.yaml").read_text())
SERVICES = COMPOSE["services"]
# the robot keeps its own archive of the raw streams (issue 7): the archiver runs on both sides
ALSO_ON = {"archiver": {"robot"}}
GENERATED = "deploy/certs/"  # made by `pipescan certs`, never committed


def mounts(svc: dict) -> dict[str, str]:
    """container path -> host path (relative to the repository) of the bind mounts."""
    out = {}
    for v in svc.get("volumes", []):
        host, container, *_ = v.split(":")
        if host.startswith("./"):
            out[container] = host[2:]
    return out


def option(command: list[str], flag: str) -> str | None:
    return command[command.index(flag) + 1] if flag in command else None


@pytest.mark.parametrize("name", list(SERVICES))
def test_command_is_a_pipescan_cli_command(name):
    command = SERVICES[name]["command"]
    assert command[0] == "pipescan"
    build_parser().parse_args(command[1:])  # argparse exits (fails the test) on an unknown command or service


@pytest.mark.parametrize("name", list(SERVICES))
def test_every_file_it_names_is_mounted_from_the_repository(name):
    svc = SERVICES[name]
    m = mounts(svc)
    for flag in ("--config", "--zenoh-config"):
        path = option(svc["command"], flag)
        if path is not None:
            assert path in m, f"{name}: {path} is not mounted"
    for container, host in m.items():
        if host.startswith(GENERATED):
            continue
        assert (ROOT / host).is_file(), f"{name}: {host} does not exist"
        assert container.startswith("/etc/pipescan/"), "site configuration lives under /etc/pipescan"


def test_certificates_mounted_are_what_pipescan_certs_makes(tmp_path):
    if shutil.which("openssl") is None:
        pytest.skip("no openssl")
    from pipescan.commands.certs import make_test_pki

    make_test_pki(tmp_path, days=1)
    for name, svc in SERVICES.items():
        for host in mounts(svc).values():
            if host.startswith(GENERATED):
                assert (tmp_path / host[len(GENERATED):]).is_file(), f"{name}: pipescan certs makes no {host}"


def test_placement_matches_graph_sides():
    graph = load_graph()
    placed: dict[str, set[str]] = {}
    for name, svc in SERVICES.items():
        side = svc["labels"]["org.pipescan.side"]
        assert side in svc["profiles"], f"{name}: side label and profile disagree"
        command = svc["command"]
        if command[1] == "service":
            service = command[2]
            assert side == graph.services[service].side or side in ALSO_ON.get(service, set()), \
                f"{name} runs {service} on the {side} side; graph.yaml says {graph.services[service].side}"
            placed.setdefault(service, set()).add(side)
            router = svc["network_mode"].removeprefix("service:")
            assert SERVICES[router]["command"][1] == "router", f"{name} must share its side's router"
            assert SERVICES[router]["labels"]["org.pipescan.side"] == side
    for service, spec in graph.services.items():
        assert spec.side in placed.get(service, set()), f"{service} is not placed on the {spec.side} side"


def test_site_configs_validate_against_each_services_model():
    for name, svc in SERVICES.items():
        command = svc["command"]
        if command[1] != "service":
            continue
        host = mounts(svc)[option(command, "--config")]
        config = load_service_config(load_service(command[2]).config_class, command[2], ROOT / host)
        assert config.bus.mode == "client" and config.bus.connect == ["tcp/127.0.0.1:7447"]


def test_raw_streams_cross_with_store_and_forward():
    for name, svc in SERVICES.items():
        command = svc["command"]
        if command[1] != "service":
            continue
        spec = load_graph().services[command[2]]
        host = mounts(svc)[option(command, "--config")]
        sf = load_service_config(load_service(command[2]).config_class, command[2], ROOT / host).bus.store_forward
        side = svc["labels"]["org.pipescan.side"]
        for stream in spec.outputs:
            crosses = any(side != load_graph().services[c].side for c in load_graph().consumers_of(stream))
            if crosses:
                assert sf.publishes(stream), f"{name} publishes {stream} across the link without a cache"
        for stream in spec.all_inputs:
            producers = load_graph().producers_of(stream)
            if any(load_graph().services[p].side != side for p in producers):
                assert sf.subscribes(stream), f"{name} receives {stream} across the link without recovery"


def test_each_side_has_its_own_named_archive_and_restores_from_it():
    """Two archivers: each answers for itself (robot, base), a service restores from its side's,
    the base fills gaps from the robot's, and each writes into its mounted volume."""
    archives = {}
    for name, svc in SERVICES.items():
        command = svc["command"]
        if command[1] != "service":
            continue
        side = svc["labels"]["org.pipescan.side"]
        config = load_service_config(load_service(command[2]).config_class, command[2],
                                     ROOT / mounts(svc)[option(command, "--config")])
        if command[2] == "archiver":
            archives[side] = config.settings
            volumes = [v.split(":")[1] for v in svc.get("volumes", []) if not v.startswith("./")]
            assert any(config.settings.path.startswith(v + "/") for v in volumes), f"{name} writes outside its volume"
        elif not load_graph().services[command[2]].serial:
            assert config.restore_archive == side, f"{name} restores from {config.restore_archive!r}"
    assert archives["robot"].archive == "robot" and archives["base"].archive == "base"
    assert archives["base"].fill_from == "robot" and archives["robot"].fill_from == ""


def test_zenoh_configs_load():
    zenoh = pytest.importorskip("zenoh")
    for f in (ROOT / "deploy" / "zenoh").glob("*.json5"):
        zenoh.Config.from_file(str(f))


def _docker_engine() -> bool:
    if shutil.which("docker") is None:
        return False
    plugin = subprocess.run(["docker", "compose", "version"], capture_output=True)
    engine = subprocess.run(["docker", "info"], capture_output=True)
    return plugin.returncode == 0 and engine.returncode == 0


@pytest.mark.skipif(not _docker_engine(), reason="no Docker engine with the compose plugin here")
def test_docker_compose_config_accepts_the_file():
    done = subprocess.run(["docker", "compose", "--profile", "robot", "--profile", "base", "config", "--quiet"],
                          cwd=ROOT, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
