"""docker-compose.yml cannot rot: each service's command runs as a local process, end to end.

No Docker engine runs here, so the test does what compose would do, by hand: it reads the
file with PyYAML, expands ``${VAR:-default}`` with the test's environment (KEYHOLE_SCENE is set
to the tiny coupled scene; the compose default takes minutes), maps the named volumes to local
folders, puts the services' addresses on loopback (``tcp://0.0.0.0:5555`` bind and
``tcp://sph-server:5555`` connect both become ``tcp://127.0.0.1:<free port>``), resolves each
command's program through the console scripts of pyproject.toml, and starts the services in
``depends_on`` order. The run must finish with the output contract of DESIGN.md.
"""

from __future__ import annotations

import json
import os
import re
import shlex
import socket
import subprocess
import sys
import tempfile
import tomllib
from pathlib import Path

import pytest
import yaml

from .helpers import ENV, kill_all

# generous limits: on a fresh machine the compose volume's numba cache is cold, so the server
# compiles every kernel inside the test (minutes when the machine is under load)
pytestmark = [pytest.mark.integration, pytest.mark.timeout(900)]

ROOT = Path(__file__).resolve().parents[2]
TINY_SCENE = "tests/data/tiny_spot_weld.toml"
SUMMARY_KEYS = {"scene", "sim_time_s", "wall_time_s", "steps", "exchanges", "particles_initial",
                "particles_evaporated", "keyhole", "energy", "stability"}
ENERGY_KEYS = {"laser_J", "absorbed_J", "enthalpy_gain_J", "evaporated_J", "residual_rel"}
# the compose volume for numba's cache, kept between test runs as docker keeps a named volume
NUMBA_CACHE = Path(tempfile.gettempdir()) / "keyhole-test-numba-cache"

_VAR = re.compile(r"\$\{(?P<name>[A-Za-z_][A-Za-z0-9_]*)(?:(?P<op>:?-)(?P<default>[^}]*))?\}|\$(?=[A-Za-z{])")


def expand(text: str, env: dict) -> str:
    """Compose's interpolation: ``${VAR}``, ``${VAR:-default}`` (unset or empty → default),
    ``${VAR-default}`` (unset → default). Anything else with ``$`` is refused, so a form the
    file starts to use and this test does not know fails loudly."""
    def sub(m):
        if m.group("name") is None:
            raise ValueError(f"unsupported interpolation at {text[m.start():m.start() + 20]!r}")
        name, op, default = m.group("name"), m.group("op"), m.group("default")
        value = env.get(name)
        if op == ":-" and not value:
            return default
        if op == "-" and value is None:
            return default
        if value is None:
            raise ValueError(f"${{{name}}} is not set and has no default")
        return value
    return _VAR.sub(sub, text)


def test_expand_follows_compose_rules():
    env = {"A": "x", "E": ""}
    assert expand("${A:-d} ${B:-d} ${E:-d} ${E-d} ${B-d} ${A}", env) == "x d d  d x"
    with pytest.raises(ValueError, match="not set"):
        expand("${NOPE}", env)
    with pytest.raises(ValueError, match="unsupported"):
        expand("$A", env)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _console_scripts() -> dict[str, list[str]]:
    """name -> argv prefix that runs the entry point with this interpreter."""
    scripts = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["scripts"]
    out = {}
    for name, target in scripts.items():
        module, func = target.split(":")
        out[name] = [sys.executable, "-c", f"import sys; from {module} import {func}; sys.exit({func}())"]
    return out


def _start_order(services: dict) -> list[str]:
    order, seen = [], set()

    def visit(name, stack=()):
        assert name in services, f"depends_on names an unknown service {name!r}"
        assert name not in stack, f"depends_on cycle through {name!r}"
        if name in seen:
            return
        deps = services[name].get("depends_on", [])
        for dep in (deps if isinstance(deps, list) else list(deps)):
            visit(dep, stack + (name,))
        seen.add(name)
        order.append(name)

    for name in services:
        visit(name)
    return order


def local_commands(compose: dict, env: dict, volume_root: Path) -> dict[str, tuple[list[str], dict]]:
    """Each service's (argv, environment) as a local process would run it."""
    services = compose["services"]
    scripts = _console_scripts()
    ports: dict[str, int] = {}  # container port -> local loopback port

    def local_port(port: str) -> int:
        return ports.setdefault(port, _free_port())

    names = "|".join(re.escape(n) for n in services)
    addr = re.compile(rf"tcp://(?:0\.0\.0\.0|{names}):(\d+)")
    out = {}
    for name, svc in services.items():
        mounts = {}
        for vol in svc.get("volumes", []):
            src, dst = vol.split(":")[:2]
            assert src in compose.get("volumes", {}), f"{name}: volume {src!r} is not declared"
            mounts[dst] = NUMBA_CACHE if src == "numba-cache" else volume_root / src

        def localise(token: str) -> str:
            token = addr.sub(lambda m: f"tcp://127.0.0.1:{local_port(m.group(1))}", token)
            for dst, local in mounts.items():
                if token == dst or token.startswith(dst + "/"):
                    token = str(local) + token[len(dst):]
            return token

        cmd = svc["command"]
        argv = shlex.split(expand(cmd, env)) if isinstance(cmd, str) else [expand(c, env) for c in cmd]
        argv = [localise(a) for a in argv]
        assert argv[0] in scripts, f"{name}: {argv[0]!r} is not a console script of pyproject.toml"
        for port in svc.get("expose", []):
            assert str(port) in ports, f"{name} exposes {port} but no command uses it"
        svc_env = dict(env)
        for key, value in (svc.get("environment") or {}).items():
            svc_env[key] = localise(expand(str(value), env))
        out[name] = (scripts[argv[0]] + argv[1:], svc_env)
    assert len(set(ports.values())) == len(ports)
    return out


def test_compose_services_run_end_to_end(tmp_path):
    compose = yaml.safe_load((ROOT / "docker-compose.yml").read_text())
    assert set(compose["services"]) == {"sph-server", "raytracer"}
    env = dict(ENV, KEYHOLE_SCENE=TINY_SCENE, KEYHOLE_RUN="compose_test")
    for var in ("KEYHOLE_BIND", "KEYHOLE_SERVER"):  # the commands must not depend on these
        env.pop(var, None)
    cmds = local_commands(compose, env, tmp_path / "volumes")
    server_argv = cmds["sph-server"][0]
    bind = server_argv[server_argv.index("--bind") + 1]
    connect = cmds["raytracer"][0][cmds["raytracer"][0].index("--connect") + 1]
    assert bind == connect and bind.startswith("tcp://127.0.0.1:"), (bind, connect)
    out = tmp_path / "volumes" / "results" / "compose_test"
    assert server_argv[server_argv.index("--out") + 1] == str(out)
    assert TINY_SCENE in server_argv
    NUMBA_CACHE.mkdir(exist_ok=True)
    procs = {}
    try:
        for name in _start_order(compose["services"]):
            argv, svc_env = cmds[name]
            with open(tmp_path / f"{name}.out", "w") as so, open(tmp_path / f"{name}.err", "w") as se:
                procs[name] = subprocess.Popen(argv, cwd=ROOT, env=svc_env, stdout=so, stderr=se)
        for name in ("sph-server", "raytracer"):
            rc = procs[name].wait(800)
            assert rc == 0, f"{name} exited {rc}: " + (tmp_path / f"{name}.err").read_text()[-3000:]
    finally:
        kill_all(*procs.values())
    summary = json.loads((out / "summary.json").read_text())
    assert SUMMARY_KEYS <= set(summary), SUMMARY_KEYS - set(summary)
    assert ENERGY_KEYS <= set(summary["energy"]), ENERGY_KEYS - set(summary["energy"])
    assert summary["scene"] == "tiny_spot_weld"
    assert summary["exchanges"] == 2 and summary["sim_time_s"] == pytest.approx(2e-4)
    assert len(summary["keyhole"]) == summary["exchanges"] + 1  # and the end time
    assert all({"t", "depth_m", "radius_m", "aspect_ratio"} <= set(k) for k in summary["keyhole"])
    assert summary["energy"]["absorbed_J"] > 0
    stls = sorted((out / "surfaces").glob("*.stl"))
    n = summary["exchanges"]
    assert [p.name for p in stls] == [f"surface_{k:04d}.stl" for k in range(n)] + [f"surface_{n:04d}_final.stl"]
    assert all(p.stat().st_size > 84 for p in stls)
    assert "served 2 surface(s)" in (tmp_path / "raytracer.err").read_text()
