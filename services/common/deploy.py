"""Deploy files (``deploy/*.yaml``): which host runs which service, with which plant and timing.

Paths inside a deploy file (robot, gains) are relative to the deploy file.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Literal

from pydantic import Field, model_validator

from contracts.fields import NonNeg, Pos, Strict
from contracts.graph import REQUIRED, SERVICES, ServiceName
from services.common.config import DEPLOY_DIR, ConfigError, load_model

DEFAULT_DEPLOY = DEPLOY_DIR / "single-host.yaml"


class RouterConfig(Strict):
    """The host's Zenoh router: endpoints it listens on and other routers it connects to."""

    listen: list[str] = Field(min_length=1)
    connect: list[str] = []


class HostConfig(Strict):
    """One host: its router and the services it runs."""

    router: RouterConfig
    services: list[ServiceName]


class RestartPolicy(Strict):
    """How the launcher restarts a crashed service: at most ``max_restarts``, backoff doubling [s]."""

    max_restarts: Annotated[int, Field(ge=0)] = 5
    backoff_s: NonNeg = 0.2
    backoff_max_s: NonNeg = 5.0


class Rates(Strict):
    """Loop rates [Hz]: the plant and the position controller (the servo loop) run at ``plant``;
    the hand-guiding chain (sensor, supervisor, impedance, simulated operator, replay) at
    ``chain``, which must divide the plant rate."""

    plant: Annotated[float, Field(gt=0, le=10_000, allow_inf_nan=False)] = 1000.0
    chain: Annotated[float, Field(gt=0, le=10_000, allow_inf_nan=False)] = 200.0

    @property
    def chain_every(self) -> int:
        """Plant cycles per chain tick."""
        return round(self.plant / self.chain)

    @property
    def chain_period(self) -> float:
        """The chain's period [s]."""
        return self.chain_every / self.plant


class Latency(Strict):
    """Declared one-way transport latency of each link [s] (what the stability check assumes)."""

    plant_position: NonNeg = 0.0003  # PlantState to the position controller
    position_plant: NonNeg = 0.0003  # MotorCommand back to the plant
    plant_sensor: NonNeg = 0.0003  # PlantState to the force sensor
    sensor_impedance: NonNeg = 0.0003  # ForceSample to the impedance
    supervisor_impedance: NonNeg = 0.0003  # DampingCommand to the impedance
    impedance_position: NonNeg = 0.0003  # JointSetpoint to the position controller


#: Shares of ``timeouts.lockstep_wait`` the stages of a lockstep cycle wait for their input (then
#: they go on without it and say so): shorter the earlier a stage is in the cycle, so a stalled
#: stage is reported where it stalled, not by the ones waiting behind it.
LOCKSTEP_CHAIN_SHARE = 0.25  # the operator (force sample), the impedance (damping command)
LOCKSTEP_SERVO_SHARE = 0.5  # the position controller (its setpoint)


class Timeouts(Strict):
    """Watchdogs [s]: the plant without motor commands (torque off, brake on), the simulated
    hand without hand commands (it lets go), and the longest a lockstep cycle waits [s of wall
    time] for a message (the plant for command k; the stages before it wait shares of it:
    :data:`LOCKSTEP_CHAIN_SHARE`, :data:`LOCKSTEP_SERVO_SHARE`). A lockstep run is deterministic
    only while no wait times out, so it is long enough to ride out a loaded machine's stall
    (raise it where the watchdog events report lockstep waits timing out) and short enough to
    notice a dead service in seconds."""

    command_stale: Pos = 0.010
    hand_stale: Pos = 0.020
    lockstep_wait: Pos = 4.0

    @property
    def chain_wait(self) -> float:
        """How long [s of wall time] a lockstep chain stage waits for its input."""
        return LOCKSTEP_CHAIN_SHARE * self.lockstep_wait

    @property
    def servo_wait(self) -> float:
        """How long [s of wall time] the lockstep position controller waits for its setpoint."""
        return LOCKSTEP_SERVO_SHARE * self.lockstep_wait


class BoardConfig(Strict):
    """Where the robot's board is (``plant: board``): its UDP ``HOST:PORT``; ``emulator``: it is
    the FMU-backed board emulator, so the gateway also sends it the simulated hand; ``key_file``:
    the board's pre-shared key (relative to the deploy file; docs/board-protocol.md). The
    emulator and, for an emulator, the gateway create it on first use; for a real board it must
    exist (the same key as in the board's firmware)."""

    address: Annotated[str, Field(pattern=r"^[^\s:]+:[0-9]{1,5}$")] = "127.0.0.1:47210"
    emulator: bool = True
    key_file: str = "keys/board.key"


class SecurityConfig(Strict):
    """mTLS and access control of every Zenoh link (services/common/security.py).

    ``certs``: the certificate folder (relative to the deploy file): one subfolder per host with
    ``ca.pem``, the deny list and ``<name>.pem``/``<name>.key`` of that host's router and
    services (``leadthrough certs DEPLOY`` makes them, with the CA in its own folder,
    ``<certs>-ca`` by default, to be kept offline; ``leadthrough up`` and the routers refuse a
    certs folder in which a ``ca.key`` is readable). ``create``: the single-machine development
    mode: make the CA and every host folder on first use, and warn that the CA key is on this
    machine (on several hosts: make them once, copy each host its own folder, ``create:
    false``); ``insecure_no_tls``: plain TCP, no authentication, no access control: anyone who
    reaches a router moves the robot. Every process of such a deployment says so on stderr.
    ``audit_denied``: each router logs every message its access control refuses (Zenoh reports
    them only in its trace log, one line per routed message, which the router filters: it costs
    the router CPU, so it is off by default).
    """

    certs: str = "certs"
    create: bool = False
    insecure_no_tls: bool = False
    audit_denied: bool = False


class Deploy(Strict):
    """A whole deployment."""

    robot: str = "robots/fum_scara.yaml"
    gains: str = "gains.yaml"
    plant: Literal["fmu", "board"] = "fmu"
    mode: Literal["lockstep", "realtime"] = "lockstep"
    rates: Rates = Rates()
    latency: Latency = Latency()
    timeouts: Timeouts = Timeouts()
    restart: RestartPolicy = RestartPolicy()
    scouting_multicast: bool = False
    # where the position controller runs (the servo loop):
    # * process: its own service; every servo cycle is a Zenoh round trip plant -> position -> plant;
    # * in_plant: in the plant's process, beside the plant (as ros2_control runs controllers in
    #   the process of the hardware interface): no servo messages on the bus, no deadline lost
    #   to a round trip; it still takes the setpoints over Zenoh and says what it does in
    #   Events. The host that lists ``position`` must be the plant's.
    servo: Literal["process", "in_plant"] = "process"
    # realtime: SCHED_FIFO priority per service, and for the hosts' routers ("router"): between
    # hosts every message passes both routers, so they are on the servo and chain paths (give
    # them more than any service: a service above its router waits on it, priority inversion)
    priority: dict[ServiceName | Literal["router"], Annotated[int, Field(ge=0, le=99)]] = {}
    hosts: dict[str, HostConfig] = Field(min_length=1)
    board: BoardConfig | None = None  # plant: board only (default: BoardConfig())
    security: SecurityConfig = SecurityConfig()
    # true: the baseline (--supervisor off) on a board plant also turns the hard layer and the
    # safety monitor off, as the simulated baseline does; every start warns. false (default): on
    # a real robot the baseline turns the supervisors off only
    unsafe_baseline: bool = False

    def keeps_layer(self, supervised: bool) -> bool:
        """Do the hard layer and the safety monitor stay on for this run? Always when supervised;
        in the baseline only on a real robot (``plant: board``) unless ``unsafe_baseline``."""
        return supervised or (self.plant == "board" and not self.unsafe_baseline)

    @model_validator(mode="after")
    def _check(self) -> Deploy:
        seen: dict[str, str] = {}
        for host, h in self.hosts.items():
            for s in h.services:
                if s in seen:
                    raise ValueError(f"service {s} is placed on both {seen[s]} and {host}")
                seen[s] = host
        missing = [s for s in REQUIRED if s not in seen]
        if "replay" in seen:
            raise ValueError("replay is started per run (leadthrough replay), not placed on a host")
        if missing:
            raise ValueError(f"no host runs {', '.join(missing)}")
        if self.servo == "in_plant" and seen.get("position") != seen.get("plant"):
            raise ValueError(
                f"servo: in_plant runs the position controller in the plant's process: place position on "
                f"the plant's host {seen.get('plant')!r}, not {seen.get('position')!r}"
            )
        want = "tcp/" if self.security.insecure_no_tls else "tls/"
        for host, h in self.hosts.items():
            for ep in (*h.router.listen, *h.router.connect):
                if not ep.startswith(want):
                    raise ValueError(
                        f"hosts.{host}.router: endpoint {ep!r}: "
                        + (
                            "security.insecure_no_tls is set: use tcp/ endpoints"
                            if self.security.insecure_no_tls
                            else "links are mutual TLS: use tls/HOST:PORT (or set security.insecure_no_tls)"
                        )
                    )
        ratio = self.rates.plant / self.rates.chain
        if ratio < 1 or abs(ratio - round(ratio)) > 1e-9:
            raise ValueError(
                f"rates.chain = {self.rates.chain} Hz does not divide the plant rate {self.rates.plant} Hz"
            )
        return self

    def priority_inversions(self) -> list[str]:
        """Warnings for a realtime deployment on several hosts whose routers run below a service
        that runs under SCHED_FIFO: every message between the hosts passes both routers, so a
        service above them waits on them (priority inversion: deliveries stall for longer than
        the link watchdog's tiers); give the routers more than any service. Empty in lockstep,
        on one host (its services reach each other over direct peer links, not through the
        router) or when nothing is prioritised."""
        services = {k: v for k, v in self.priority.items() if k != "router" and v > 0}
        if self.mode != "realtime" or len(self.hosts) < 2 or not services:
            return []
        top = max(services.values())
        router = self.priority_of("router")
        if router > top:
            return []
        over = ", ".join(f"{k} {v}" for k, v in sorted(services.items()) if v >= router)
        what = f"SCHED_FIFO {router}" if router else "normal priority"
        return [
            f"priority: the routers run at {what}, not above {over}: every service waits on messages "
            f"the routers carry (priority inversion); give them more (priority: {{router: {min(top + 5, 99)}}})"
        ]

    def servo_over_bus(self) -> list[str]:
        """A warning for a realtime deployment whose servo loop is a Zenoh round trip per cycle
        (``servo: process``): the round trip through two Python sessions takes much of the 1 ms
        cycle, so the loop misses its deadlines on a small machine; run the position controller
        in the plant's process (``servo: in_plant``). Empty in lockstep or with ``servo:
        in_plant``."""
        if self.mode != "realtime" or self.servo != "process":
            return []
        return [
            "servo: process in realtime: every 1 kHz servo cycle is a Zenoh round trip plant -> position -> plant, "
            "which takes much of the 1 ms cycle and misses deadlines on a small machine; "
            "run the position controller in the plant's process (servo: in_plant)"
        ]

    def priority_of(self, service: str) -> int:
        """SCHED_FIFO priority of ``service`` (0: normal scheduling); realtime mode only.

        In lockstep the loop runs as fast as the chain answers, and a SCHED_FIFO servo path
        would starve everything else (the recorder, a restarting service) on a small machine.
        """
        if self.mode != "realtime":
            return 0
        return next((v for k, v in self.priority.items() if k == service), 0)

    def processes_on(self, host: str) -> list[ServiceName]:
        """The services of ``host`` that run as processes of their own (in the graph's order):
        all it lists, but ``position`` with ``servo: in_plant`` (the plant's process runs it)."""
        return [
            s
            for s in sorted(self.hosts[host].services, key=SERVICES.index)
            if not (s == "position" and self.servo == "in_plant")
        ]

    @property
    def servo_latency(self) -> float:
        """Transport latency of the servo round trip [s]: plant_position + position_plant, or 0
        with ``servo: in_plant`` (a function call in the plant's process)."""
        return 0.0 if self.servo == "in_plant" else self.latency.plant_position + self.latency.position_plant

    def host_of(self, service: str) -> str:
        """Name of the host that runs ``service``."""
        for host, h in self.hosts.items():
            if service in h.services:
                return host
        raise KeyError(service)


class LoadedDeploy:
    """A deploy file with its paths resolved."""

    def __init__(self, path: Path, deploy: Deploy) -> None:
        self.path = path
        self.deploy = deploy
        self.robot_path = (path.parent / deploy.robot).resolve()
        self.gains_path = (path.parent / deploy.gains).resolve()
        self.certs_dir = (path.parent / deploy.security.certs).resolve()
        self.board_key_path = (path.parent / (deploy.board or BoardConfig()).key_file).resolve()
        #: where this process's own identities are, when not in its host's folder of ``certs_dir``
        #: (a systemd unit's credentials: :func:`services.runtime.process.use_credentials`)
        self.own_certs: Path | None = None
        for field, p in (("robot", self.robot_path), ("gains", self.gains_path)):
            if not p.is_file():
                raise ConfigError(f"{path}: {field}: no such file {p}")


def load_deploy(path: Path | str = DEFAULT_DEPLOY) -> LoadedDeploy:
    """Load and validate a deploy file (errors name the file and the field)."""
    p = Path(path).resolve()
    return LoadedDeploy(p, load_model(p, Deploy))
