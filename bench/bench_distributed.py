"""One consensus round between agent processes over Zenoh against the same round in one process.

For N agents (3, 10, 30 by default), N processes each run a GPNode with some fused data on its own Zenoh session
(loopback, multicast scouting off, sealed messages: consensus/zenoh_transport.py). The driver, as the station,
publishes a sealed step trigger; each agent runs one round of `consensus_rounds` (publish its state, wait for its
neighbours' states of the round, merge) and replies. Round latency: from the trigger's publish to the last
agent's reply, at the driver (so it includes one station -> agent and one agent -> station hop). Rounds are
sequential. `--teams 1 7` runs each N also with the agents in teams of 7 per process (one Zenoh session, one
check of each remote state per process, co-located states in memory: docs/distribution.md §9), in the same run;
a team replies once, and its CPU is shared out over its members. The in-process baseline is the same round on
the same graph: every node publishes its wire form on an InProcessBus, then every node receives and merges
(ConsensusNodes' inner loop).

Reported per N: p50/p99 round latency (distributed, in-process, their ratio), GP messages published and
delivered per second, GP bytes delivered per second, CPU per agent process (share of one core, mean and max)
and of the driver, rounds with an exclusion. The graph is the policy's: d_comm 2.0 on [-1, 1]^2, max-degree
weights. The machine is shared: note `uptime` with the figures and compare the ratio to in-process.
`--against REV` runs REV's version of this bench on REV's code and this one on the working tree, alternating
`--repeats` times in fresh processes, and prints the medians side by side (docs/distribution.md §7).
`--flight N` instead flies `cfswarm dry-run --distributed`'s mission scaled to N vehicles through the real stack
(one agent process each) and reports its policy steps against their period, missing replies and the replay.
Usage: python bench/bench_distributed.py [--agents 3 10 30] [--rounds 60] [--mesh] [--teams 1 7]
       python bench/bench_distributed.py [--agents 3 10 30] --against REV --repeats 2
       python bench/bench_distributed.py --flight 49 [--mission-s 4] [--agents-per-process 7]
       python bench/bench_distributed.py --pipeline 49 --teams 7 1 [--steps 25]  (the distributed step, no lab)
       python bench/bench_distributed.py --receive [--agents 3 10 30 49]   (one agent's receive path alone)
       python bench/bench_distributed.py --merge 1 7 25 [--agents 49]  (a team's merges: one call against one by one)
       python bench/bench_distributed.py --floor 5 7000   (Zenoh's own CPU per message: 5 subscribers, 7 KB)
       python bench/bench_distributed.py --burst 29 7000  (a receiver's, when 29 neighbours' states come at once)
       python bench/bench_distributed.py --step --agents 10 49 [--policy policy/models/maddpg_a3t3o2]
           (an agent's maps, observation, policy per step: its own row against all N rows, same run)
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import re
import secrets
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import zenoh

from cfswarm.consensus.graph import comm_graph
from cfswarm.consensus.node import GPNode
from cfswarm.consensus.transport import InProcessBus, InProcessTransport
from cfswarm.consensus.zenoh_transport import (
    STATION,
    FlightBus,
    Sealed,
    ZenohSettings,
    ZenohTransport,
    consensus_rounds,
    read_flight_key,
    seal,
    write_flight_key,
    zenoh_config,
)
from cfswarm.policy.env import GPParams

GP = GPParams()
ROUND_DEADLINE_S = 2.0  # generous: the figure of interest is the latency, not the exclusions of a loaded machine


def graph(n: int) -> tuple[np.ndarray, np.ndarray]:
    positions = np.random.default_rng(n).uniform(-1.0, 1.0, (n, 2))
    adjacency = comm_graph(positions, GP.d_comm, active=np.ones(n, dtype=bool))
    return adjacency, GP.weights(adjacency)


def make_node(i: int, n: int) -> GPNode:
    node = GPNode(i, range(n), basis=GP.basis(), config=GP.gp_config())
    rng = np.random.default_rng(1000 + i)
    node.fuse(rng.uniform(-1, 1, (20, 2)), rng.normal(size=20))
    return node


def settings(
    prefix: str, key: bytes, hub: str, first: bool, mesh: list[int] | None = None, index: int = 0
) -> ZenohSettings:
    """Gossip (every agent connects to the hub and learns the others from it), or with `mesh` (each agent's
    port) a full mesh: agent i listens on its port and connects to the hub and to every agent before it."""
    if first:
        return ZenohSettings(prefix, key, listen=(hub,), round_deadline_s=ROUND_DEADLINE_S, gossip=mesh is None)
    if mesh is None:
        return ZenohSettings(
            prefix, key, listen=("tcp/127.0.0.1:0",), connect=(hub,), round_deadline_s=ROUND_DEADLINE_S
        )
    return ZenohSettings(
        prefix,
        key,
        listen=(f"tcp/127.0.0.1:{mesh[index]}",),
        connect=(hub, *(f"tcp/127.0.0.1:{port}" for port in mesh[:index])),
        round_deadline_s=ROUND_DEADLINE_S,
        gossip=False,
    )


# -- one agent process (a team of one or more agents) -----------------------------------------------------------
def agent_main(team: list[int], n: int, prefix: str, key_file: Path, hub: str, mesh: list[int] | None) -> None:
    adjacency, weights = graph(n)
    nodes = [make_node(i, n) for i in team]
    neighbours = {i: {int(j): float(weights[i, j]) for j in np.flatnonzero(adjacency[i])} for i in team}
    index = team[0]  # the team's reply, its mesh port
    triggers: list[Sealed] = []
    arrived = threading.Condition()

    def on_trigger(sealed: Sealed) -> None:
        with arrived:
            triggers.append(sealed)
            arrived.notify()

    with FlightBus(
        settings(prefix, read_flight_key(key_file), hub, False, mesh, index), team, [*range(n), STATION]
    ) as bus:
        transport = ZenohTransport(bus)
        bus.subscribe("pose", on_trigger)
        bus.join()
        bus.wait_for_members([*range(n), STATION], 120.0)
        bus.announce_ready()
        cpu_start = time.process_time()
        while True:
            with arrived:
                arrived.wait_for(lambda: triggers, 60.0)
                if not triggers:
                    return
                trigger = triggers.pop(0)
            command = json.loads(trigger.body)
            if command.get("stop"):
                bus.put(
                    "action",
                    index,
                    trigger.step,
                    0,
                    json.dumps({"cpu_s": time.process_time() - cpu_start, "rejected": dict(bus.rejected)}).encode(),
                )
                time.sleep(0.5)  # let the reply leave before the session closes
                return
            if command.get("reset_cpu"):
                cpu_start = time.process_time()
            records = consensus_rounds(nodes, transport, trigger.step, trigger.step, neighbours, 1, ROUND_DEADLINE_S)
            excluded = sum(len(r.excluded) for r in records)
            bus.put("action", index, trigger.step, 0, json.dumps({"excluded": excluded}).encode())


# -- a distributed dry-run flight at N vehicles ------------------------------------------------------------------
def flight(n: int, mission_s: float, folder: Path, agents_per_process: int = 1) -> None:
    """`cfswarm dry-run --distributed`'s flight with n vehicles (bench_scale's scaled mission, 17 per radio) through
    the real stack (one agent process each, or one per team of `agents_per_process`; the launcher's loopback
    [distribution]), the recorder on; prints the
    policy steps run of those scheduled, start -> apply against the step period, the steps with an agent's
    reply missing, and `cfswarm replay --verify`'s verdict. The agents log each round's exclusions (stderr)."""
    root = Path(__file__).resolve().parents[1]
    sys.path[:0] = [str(root / "bench"), str(root)]
    from bench_scale import scale_config
    from cfswarm.deploy.agent.launcher import JoinedAgents
    from cfswarm.deploy.commands._flight import summarise
    from cfswarm.deploy.radio.base import LinkError
    from cfswarm.deploy.radio.factory import VehicleSwarm
    from cfswarm.deploy.recording.reader import FlightLog
    from cfswarm.deploy.station.runner import fly, mocap_source
    from cfswarm.deploy.station.virtual_lab import VirtualLab

    cfg = scale_config(n, -(-n // 17), "broadcast", mission_s, "crazyradio-pa")  # bench_scale's 49x3
    teams = dataclasses.replace(cfg.distribution, agents_per_process=agents_per_process)
    cfg = dataclasses.replace(cfg, distribution=teams)
    plan_ms: list[float] = []

    def measure(output) -> None:
        if output.policy_step is not None:
            plan_ms.append((output.t_ns - output.policy_step.started_ns) / 1e6)

    log = folder / f"flight-{n}.mcap"
    started = time.perf_counter()
    # As `cfswarm dry-run --distributed` does it (launcher.JoinedAgents): the agents, then the station's end of the
    # flight until every agent is ready (their mesh formed), and only then the virtual lab and the radios.
    joining = time.monotonic()
    with JoinedAgents(cfg, root) as agents:
        print(
            f"N={n}: {len(agents.processes)} agent processes (teams of up to {agents_per_process}) started and ready "
            f"after {time.monotonic() - joining:.0f} s (load {os.getloadavg()[0]:.1f})"
        )
        with VirtualLab(cfg) as lab:
            source = mocap_source(lab.cfg)
            try:
                with VehicleSwarm(lab.cfg.vehicles, folder / "toc", estop_watchdog=cfg.safety.estop_watchdog) as swarm:
                    flight_cfg = dataclasses.replace(lab.cfg, distribution=agents.cfg.distribution)
                    summary = fly(
                        flight_cfg,
                        swarm,
                        source,
                        "bench",
                        log,
                        show_view=False,
                        on_tick=measure,
                        pipeline=agents.pipeline,
                    )
            except LinkError as error:  # a starved virtual lab: the figure is that it did not fly
                print(f"N={n}: no flight, the radios did not connect (load {os.getloadavg()[0]:.1f}): {error}")
                return
            finally:
                source.close()
    print(f"N={n}: flight of {time.perf_counter() - started:.0f} s (agents' start-up included)")
    _code, lines = summarise(summary)
    print("\n".join(f"  {line}" for line in lines))
    if not plan_ms:
        return
    with FlightLog.open(log) as flight_log:
        missing_steps = sum(
            any(agent.get("missing") for agent in message.data["agents"].values())
            for message in flight_log.messages(["/gp/state"])
        )
    period_ms = 1e3 * cfg.workspace.policy_step_s
    done = subprocess.run(
        [str(Path(sys.executable).with_name("cfswarm")), "replay", str(log), "--verify"], capture_output=True, text=True
    )
    verdict = next((line.strip() for line in done.stdout.splitlines() if "bit-identical" in line), "")
    landed = sum(vehicle.describe().startswith("landed (mission complete") for vehicle in summary.outcome.vehicles)
    print(
        f"  policy steps {summary.policy_steps}/{cfg.policy_steps}, start -> apply p50 {np.percentile(plan_ms, 50):.0f} "
        f"ms p99 {np.percentile(plan_ms, 99):.0f} ms (period {period_ms:.0f} ms); steps with a missing reply "
        f"{missing_steps}; {landed}/{n} landed at the mission's end; "
        f"replay --verify exit {done.returncode}: {verdict or done.stdout.strip()[-300:]}"
    )


# -- the distributed policy step without the lab --------------------------------------------------------------
def pipeline_steps(n: int, team_size: int, steps: int) -> None:
    """The station's end of `cfswarm dry-run --distributed`'s flight at n vehicles (bench_scale's mission) and its
    agent processes in teams of `team_size` (launcher.JoinedAgents), without the virtual lab and the radios: `plan`
    of `steps` policy steps of random poses, paced at the policy period as a flight paces them. Prints the first
    step apart (its processes' first use of every code path), the others' plan and broadcast -> last reply p50 / p99,
    and the CPU per step of the agent processes together and of the station."""
    root = Path(__file__).resolve().parents[1]
    sys.path[:0] = [str(root / "bench"), str(root)]
    from bench_scale import scale_config
    from cfswarm.deploy.agent.launcher import JoinedAgents
    from cfswarm.deploy.station.planner import StepInputs

    cfg = scale_config(n, -(-n // 17), "broadcast", 4.0, "crazyradio-pa")
    cfg = dataclasses.replace(cfg, distribution=dataclasses.replace(cfg.distribution, agents_per_process=team_size))
    period_s = cfg.workspace.policy_step_s
    joining = time.monotonic()
    with JoinedAgents(cfg, root) as agents:
        ready_s = time.monotonic() - joining
        pipeline = agents.pipeline
        put, replies_in = pipeline.bus.put, {}

        def timed_put(*args: object) -> int:
            replies_in["put"] = time.perf_counter()
            return put(*args)

        pipeline.bus.put = timed_put
        beliefs = pipeline.beliefs

        def timed_beliefs(*args: object):  # called once the step's replies are in (or its deadline passed)
            replies_in["in"] = time.perf_counter()
            return beliefs(*args)

        pipeline.beliefs = timed_beliefs
        clock = os.sysconf("SC_CLK_TCK")

        def agents_cpu_s() -> float:
            total = 0
            for process in agents.processes.values():
                fields = Path(f"/proc/{process.pid}/stat").read_text().rsplit(")", 1)[1].split()
                total += int(fields[11]) + int(fields[12])  # utime, stime
            return total / clock

        rng = np.random.default_rng(0)
        plan_ms, reply_ms, missing = [], [], 0
        for step in range(steps):
            if step == 1:
                cpu_agents, cpu_station = agents_cpu_s(), time.process_time()
            inputs = StepInputs(
                step,
                1_000_000_000 + step * int(period_s * 1e9),
                rng.uniform(-0.9, 0.9, (n, 2)),
                np.ones(n, dtype=bool),
                rng.uniform(-0.05, 0.05, (n, 2)),
            )
            started = time.perf_counter()
            pipeline.plan(inputs)
            plan_ms.append((time.perf_counter() - started) * 1e3)
            reply_ms.append((replies_in["in"] - replies_in["put"]) * 1e3)
            missing += bool(pipeline.missing[step])
            time.sleep(max(0.0, period_s - plan_ms[-1] / 1e3))
        cpu_agents, cpu_station = agents_cpu_s() - cpu_agents, time.process_time() - cpu_station
    later = steps - 1
    print(
        f"pipeline N={n}, {len(agents.processes)} processes (teams of up to {team_size}), ready after {ready_s:.0f} s: "
        f"first step plan {plan_ms[0]:.0f} ms (broadcast -> last reply {reply_ms[0]:.0f} ms); the next {later}: plan "
        f"p50 {np.percentile(plan_ms[1:], 50):.0f} / p99 {np.percentile(plan_ms[1:], 99):.0f} ms, broadcast -> last "
        f"reply p50 {np.percentile(reply_ms[1:], 50):.0f} / p99 {np.percentile(reply_ms[1:], 99):.0f} ms (period "
        f"{period_s * 1e3:.0f} ms); CPU a step: agents {cpu_agents / later * 1e3:.0f} ms, station "
        f"{cpu_station / later * 1e3:.0f} ms; steps with a reply missing {missing} (load {os.getloadavg()[0]:.1f})"
    )


# -- an agent's step beside its rounds ----------------------------------------------------------------------------
def agent_step_ms(n: int, policy_path: str | None = None, calls: int = 10) -> dict[str, float]:
    """CPU in ms of what an agent of the n-vehicle flight (bench_scale's scaled mission; its classical
    policy, or the exported `policy_path` as a flight loads it, row by row) does each step beside its rounds: its
    own maps, then its observation and its policy on its own row (deploy/agent/process.py, docs/distribution.md
    §8), against the observation and the policy of all n rows with its maps in every row (what an agent did
    before, so that its row had the in-process batch's bits), in the same run. `rows_equal` checks that its row is
    the same bits either way, for every agent."""
    root = Path(__file__).resolve().parents[1]
    sys.path[:0] = [str(root / "bench"), str(root)]
    from bench_scale import scale_config
    from cfswarm.consensus.grid import MapGrid
    from cfswarm.deploy.station.belief import belief_maps, build_graph
    from cfswarm.deploy.station.contract import flight_gp
    from cfswarm.deploy.station.planner import act, policy_obstacles
    from cfswarm.deploy.station.runner import make_policy
    from cfswarm.policy.observation import build_observation

    cfg = scale_config(n, -(-n // 17), "broadcast", 4.0, "crazyradio-pa")
    if policy_path is not None:  # loaded as a distributed flight loads it: its actor row by row (§8)
        distribution = dataclasses.replace(cfg.distribution, mode="zenoh")
        cfg = dataclasses.replace(
            cfg, mission=dataclasses.replace(cfg.mission, policy=policy_path), distribution=distribution
        )
    policy, environment = make_policy(cfg, 0)
    policy.reset(0)
    spec, gp = environment.observation_spec, flight_gp(cfg, environment)
    grid, basis, obstacles = MapGrid(spec.image_size, spec.image_size), gp.basis(), policy_obstacles(cfg)
    rng = np.random.default_rng(0)
    positions, velocities = rng.uniform(-0.9, 0.9, (n, 2)), rng.normal(0.0, 0.2, (n, 2))
    adjacency = build_graph(positions, np.ones(n, dtype=bool), gp).adjacency
    matrix, vector = 3.0 * np.eye(basis.dim)[None], rng.normal(0.0, 1.0, (1, basis.dim))

    def timed(function):
        function()
        started = time.process_time()  # every thread's: torch runs a forward pass on its own threads too
        for _ in range(calls):
            result = function()
        return result, (time.process_time() - started) / calls * 1e3

    (mean, std), maps_ms = timed(lambda: belief_maps(basis, gp.gp_config(), grid, matrix, vector, n))
    every = (np.repeat(mean, n, axis=0), np.repeat(std, n, axis=0))
    observation, observation_ms = timed(
        lambda: build_observation(*every, positions, velocities, adjacency, obstacles, spec)
    )
    actions, act_ms = timed(lambda: act(policy, observation, n)[0])

    def own(i: int):
        return build_observation(
            mean, std, positions, velocities[i : i + 1], adjacency[i : i + 1], obstacles, spec, rows=(i,)
        )

    mine, own_observation_ms = timed(lambda: own(n // 2))
    _, own_act_ms = timed(lambda: act(policy, mine, 1)[0])
    rows_equal = sum(act(policy, own(i), 1)[0].tobytes() == actions[i : i + 1].tobytes() for i in range(n))
    batched_ms = None
    if getattr(policy, "row_by_row", False):  # an exported actor: also its forward pass over the batch at once
        policy.row_by_row = False
        batched_ms = timed(lambda: act(policy, observation, n)[0])[1]
    return {
        "act_batched": batched_ms,
        "maps": maps_ms,
        "observation": observation_ms,
        "act": act_ms,
        "own_observation": own_observation_ms,
        "own_act": own_act_ms,
        "rows_equal": rows_equal,
    }


def batch_rounding(path: str, n: int) -> dict[str, object]:
    """For an exported actor on each backend: how many of n random rows come out of one batched forward pass with
    other bits than from a forward pass of that row alone, and by how much at most (docs/distribution.md §8)."""
    from cfswarm.policy.runtime import BACKENDS, load_policy

    rng = np.random.default_rng(0)
    found: dict[str, object] = {}
    for backend in BACKENDS:
        try:
            run = load_policy(path, backend=backend)._run
        except Exception as error:  # noqa: BLE001 - a backend that is not installed is reported, not measured
            found[backend] = f"not measured ({error})"
            continue
        images = rng.uniform(-1.0, 1.5, (n, 3, 32, 32)).astype(np.float32)
        velocities = rng.uniform(-1.0, 1.0, (n, 2)).astype(np.float32)
        batched = np.asarray(run(images, velocities))
        alone = np.concatenate([np.asarray(run(images[i : i + 1], velocities[i : i + 1])) for i in range(n)])
        differ = int(np.sum(np.any(alone != batched, axis=-1)))
        found[backend] = f"{differ} of {n} rows differ alone, by up to {np.abs(alone - batched).max():.1e}"
    return found


# -- Zenoh's own cost per message --------------------------------------------------------------------------------
FLOOR_S = 8.0  # how long the publisher sends, after the subscribers have had time to connect


def floor(subscribers: int, size: int) -> None:
    """One publisher (this process, listening on loopback) and `subscribers` processes, each a bare Zenoh session
    (zenoh_config: multicast off, no shared memory) with a callback that only takes the payload's bytes: the CPU
    a subscriber process spends per received message (its idle session's own keep-alives included), and the
    publisher per put, at 200 puts/s."""
    hub = f"tcp/127.0.0.1:{free_port()}"
    session = zenoh.open(zenoh_config(ZenohSettings("cfswarm/floor", bytes(32), listen=(hub,))))
    try:
        processes = [
            subprocess.Popen([sys.executable, __file__, "--floor-subscriber", hub], stdout=subprocess.PIPE, text=True)
            for _ in range(subscribers)
        ]
        publisher = session.declare_publisher(
            "cfswarm/floor/x", congestion_control=zenoh.CongestionControl.BLOCK, express=True
        )
        time.sleep(5.0)  # the subscribers import, connect and declare
        payload, puts = bytes(size), 0
        started, cpu = time.monotonic(), time.process_time()
        while time.monotonic() - started < FLOOR_S:
            publisher.put(payload)
            puts += 1
            time.sleep(0.005)
        cpu = time.process_time() - cpu
        per_message = sorted(float(p.communicate(timeout=60)[0].split()[0]) for p in processes)
    finally:
        session.close()  # type: ignore[no-untyped-call]
    print(
        f"floor: {subscribers} subscribers, {size} B payloads: subscriber CPU per message "
        f"{', '.join(f'{us:.0f}' for us in per_message)} us; publisher {1e6 * cpu / puts:.0f} us CPU per put "
        f"({1e6 * cpu / puts / subscribers:.0f} us per subscriber, its 5 ms sleeps included)"
    )


def floor_subscriber(hub: str) -> None:
    session = zenoh.open(zenoh_config(ZenohSettings("cfswarm/floor", bytes(32), connect=(hub,))))
    received = [0]

    def on_sample(sample: zenoh.Sample) -> None:
        sample.payload.to_bytes()
        received[0] += 1

    session.declare_subscriber("cfswarm/floor/*", on_sample)
    time.sleep(5.0)
    count, cpu = received[0], time.process_time()
    time.sleep(FLOOR_S - 1.0)  # inside the publisher's sending window
    count, cpu = received[0] - count, time.process_time() - cpu
    session.close()  # type: ignore[no-untyped-call]
    print(f"{1e6 * cpu / max(count, 1):.1f} {count}")


BURST_PERIOD_S = 0.02  # the publishers put at once every 20 ms, as a round's states arrive
BURST_WINDOW_S = 5.0  # the receiver's measurement, once every publisher sends


def burst(publishers: int, size: int) -> None:
    """One receiver process listening on loopback and `publishers` processes connected to it, each on its own
    link (as an agent's neighbours in the peer mesh), all putting at the same instant every 20 ms: the receiver's
    CPU per message when a round's states come in a burst, and the share of them delivered."""
    listen = f"tcp/127.0.0.1:{free_port()}"
    receiver = subprocess.Popen(
        [sys.executable, __file__, "--burst-receiver", listen], stdout=subprocess.PIPE, text=True
    )
    time.sleep(2.0)  # listening before the publishers connect
    senders = [
        subprocess.Popen([sys.executable, __file__, "--burst-publisher", listen, str(i), str(size)])
        for i in range(publishers)
    ]
    us, count = receiver.communicate(timeout=120)[0].split()
    for sender in senders:
        sender.wait(60)
    expected = publishers * BURST_WINDOW_S / BURST_PERIOD_S
    print(
        f"burst: {publishers} publishers x {size} B every {1e3 * BURST_PERIOD_S:.0f} ms: receiver CPU per message "
        f"{float(us):.0f} us, {int(count) / expected:.0%} of the messages delivered in the window"
    )


def burst_publisher(endpoint: str, index: int, size: int) -> None:
    session = zenoh.open(zenoh_config(ZenohSettings("cfswarm/floor", bytes(32), connect=(endpoint,))))
    publisher = session.declare_publisher(
        f"cfswarm/floor/{index}", congestion_control=zenoh.CongestionControl.BLOCK, express=True
    )
    payload = bytes(size)
    time.sleep(5.0)
    end = time.time() + BURST_WINDOW_S + 8.0  # outlasts the receiver's window, whichever publisher starts last
    while time.time() < end:
        time.sleep(max(0.0, (int(time.time() / BURST_PERIOD_S) + 1) * BURST_PERIOD_S - time.time()))  # wall clock
        publisher.put(payload)
    session.close()  # type: ignore[no-untyped-call]


def burst_receiver(listen: str) -> None:
    session = zenoh.open(zenoh_config(ZenohSettings("cfswarm/floor", bytes(32), listen=(listen,))))
    received = [0]

    def on_sample(sample: zenoh.Sample) -> None:
        sample.payload.to_bytes()
        received[0] += 1

    session.declare_subscriber("cfswarm/floor/*", on_sample)
    waited = time.monotonic()
    while not received[0] and time.monotonic() - waited < 60.0:
        time.sleep(0.05)
    time.sleep(2.0)  # every publisher has started
    count, cpu = received[0], time.process_time()
    time.sleep(BURST_WINDOW_S)
    count, cpu = received[0] - count, time.process_time() - cpu
    session.close()  # type: ignore[no-untyped-call]
    print(f"{1e6 * cpu / max(count, 1):.1f} {count}")


# -- against an earlier commit ---------------------------------------------------------------------------------
_RECEIVE = re.compile(r"receive N=(\d+) degree \d+: ([\d.]+) us")
_ROW = re.compile(r"N=\s*(\d+) .*round p50\s+([\d.]+) ms p99\s+([\d.]+) ms \| in-process p50\s+([\d.]+) ms")


def compare(args: argparse.Namespace) -> None:
    """This bench on the working tree and REV's bench on REV's code (bench_policy_step.export_tree), alternating
    in fresh processes, so both sides see the same machine; prints each run's rows and the medians side by side."""
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from bench_policy_step import REPO, export_tree

    rows: dict[str, dict[int, list[tuple[float, float, float]]]] = {args.against: {}, "working tree": {}}
    receive: dict[str, dict[int, list[float]]] = {args.against: {}, "working tree": {}}
    with tempfile.TemporaryDirectory() as folder:
        export_tree(args.against, Path(folder))
        old_script = Path(folder) / "bench_distributed.py"
        old_script.write_bytes(
            subprocess.run(
                ["git", "-C", str(REPO), "show", f"{args.against}:bench/bench_distributed.py"],
                check=True,
                capture_output=True,
            ).stdout
        )
        common = ["--agents", *map(str, args.agents), "--rounds", str(args.rounds), "--warmup", str(args.warmup)]
        common += ["--mesh"] if args.mesh else []
        for repeat in range(args.repeats):
            for side in sorted(rows, reverse=repeat % 2 == 1):  # each side goes first every other time
                old = side == args.against
                env = {**os.environ, **({"PYTHONPATH": str(Path(folder) / "pkg")} if old else {})}
                script = old_script if old else Path(__file__).resolve()
                done = subprocess.run([sys.executable, str(script), *common], capture_output=True, text=True, env=env)
                for line in done.stdout.splitlines():
                    print(f"[{side}] {line}")
                    match = _ROW.search(line)
                    if match:
                        n, p50, p99, local = match.groups()
                        rows[side].setdefault(int(n), []).append((float(p50), float(p99), float(local)))
                if done.returncode:
                    print(f"[{side}] failed ({done.returncode}): {done.stderr.strip()[-2000:]}")
                # the receive path alone, by this script's --receive on either side's code
                done = subprocess.run(
                    [sys.executable, str(Path(__file__).resolve()), "--receive", "--agents", *map(str, args.agents)],
                    capture_output=True,
                    text=True,
                    env=env,
                )
                for line in done.stdout.splitlines():
                    print(f"[{side}] {line}")
                    match = _RECEIVE.search(line)
                    if match:
                        receive[side].setdefault(int(match.group(1)), []).append(float(match.group(2)))
    print(
        f"| N | {args.against} p50 / p99 (in-process p50) | working tree p50 / p99 (in-process p50) | p50 ratio "
        f"| receive path {args.against} / working tree (CPU a round) |"
    )
    print("|---|---|---|---|---|")
    for n in args.agents:
        before, after = rows[args.against].get(n), rows["working tree"].get(n)
        old_us, new_us = (float(np.median(receive[side].get(n, [np.nan]))) for side in receive)
        if not (before and after):
            continue
        b, a = (np.median(np.array(r), axis=0) for r in (before, after))
        print(
            f"| {n} | {b[0]:.1f} / {b[1]:.1f} ms ({b[2]:.1f}) | {a[0]:.1f} / {a[1]:.1f} ms ({a[2]:.1f}) "
            f"| {b[0] / a[0]:.2f}x | {old_us:.0f} / {new_us:.0f} us ({old_us / new_us:.2f}x) |"
        )


# -- the driver ----------------------------------------------------------------------------------------------
def free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return int(probe.getsockname()[1])


def in_process_round_ms(n: int, rounds: int) -> np.ndarray:
    adjacency, weights = graph(n)
    nodes = [make_node(i, n) for i in range(n)]
    bus = InProcessBus()
    transports = [InProcessTransport(bus, i) for i in range(n)]
    rows = [{int(j): float(weights[i, j]) for j in np.flatnonzero(adjacency[i])} for i in range(n)]
    times = []
    for step in range(rounds):
        start = time.perf_counter()
        for node, transport in zip(nodes, transports):
            node.publish(transport, step)
        for node, transport, row in zip(nodes, transports, rows):
            node.merge(transport.receive(row.keys()), row)
        times.append((time.perf_counter() - start) * 1e3)
    return np.array(times)


def receive_us(n: int, repeats: int = 5, calls: int = 40) -> tuple[int, float]:
    """Agent 0's receive path of one round, alone: GPNode.merge of its neighbours' wire-form states (decode,
    validate, merge), thread CPU time per round in us, the median of `repeats` runs of `calls` rounds; and how
    many neighbours. Only the public API (node.merge of bytes), so it runs on an earlier commit's code too."""
    adjacency, weights = graph(n)
    row = {int(j): float(weights[0, j]) for j in np.flatnonzero(adjacency[0])}
    node = make_node(0, n)
    payloads = [make_node(j, n).to_message(0).encode() for j in row]
    samples = []
    for _ in range(repeats):
        started = time.thread_time()
        for _ in range(calls):
            node.merge([bytes(p) for p in payloads], row)  # fresh bytes objects: nothing cached between rounds
        samples.append((time.thread_time() - started) / calls * 1e6)
    return len(row), float(np.median(samples))


def team_merge_ms(n: int, team_size: int, repeats: int = 6, calls: int = 10) -> tuple[float, float, bool]:
    """A team's receive side of one round at n agents, as a team process runs it (its members' states in memory,
    the others decoded once from the wire form): every member's GPNode.merge one by one, against one merge_team call
    (docs/distribution.md §9); thread CPU ms per round, medians of `repeats` alternating runs of `calls` rounds; and
    whether both gave every member the same bytes."""
    from cfswarm.consensus.message import GPStateMessage
    from cfswarm.consensus.node import merge_team

    adjacency, weights = graph(n)
    team = range(team_size)
    rows = {i: {int(j): float(weights[i, j]) for j in np.flatnonzero(adjacency[i])} for i in team}
    remote = [make_node(j, n) for j in range(team_size, n)]

    def round_states(nodes: list[GPNode]) -> dict[int, GPStateMessage]:
        states = {node.agent_id: node.to_message(0) for node in nodes}
        states.update({o.agent_id: GPStateMessage.decode(o.to_message(0).encode()) for o in remote})
        return states

    def one_by_one(nodes: list[GPNode]) -> None:
        states = round_states(nodes)
        for node in nodes:
            node.merge([states[s] for s in sorted(rows[node.agent_id].keys() & states.keys())], rows[node.agent_id])

    def in_one_call(nodes: list[GPNode]) -> None:
        states = round_states(nodes)
        heard = [[states[s] for s in sorted(rows[node.agent_id].keys() & states.keys())] for node in nodes]
        merge_team(nodes, heard, [rows[node.agent_id] for node in nodes])

    sides = {one_by_one: [make_node(i, n) for i in team], in_one_call: [make_node(i, n) for i in team]}
    times: dict[object, list[float]] = {side: [] for side in sides}
    for _ in range(repeats):
        for side, nodes in sides.items():
            started = time.thread_time()
            for _ in range(calls):
                side(nodes)
            times[side].append((time.thread_time() - started) / calls * 1e3)
    a, b = sides.values()
    same = all(
        x.sums.matrix.tobytes() == y.sums.matrix.tobytes() and x.sums.vector.tobytes() == y.sums.vector.tobytes()
        for x, y in zip(a, b)
    )
    return float(np.median(times[one_by_one])), float(np.median(times[in_one_call])), same


def distributed(n: int, rounds: int, warmup: int, folder: Path, mesh: bool, team_size: int = 1) -> dict:
    key_file = folder / f"key-{n}-{team_size}"
    write_flight_key(key_file)
    prefix, hub = f"cfswarm/bench-{secrets.token_hex(4)}", f"tcp/127.0.0.1:{free_port()}"
    replies: dict[int, dict[int, dict]] = {}
    arrived = threading.Condition()
    teams = [list(range(k, min(k + team_size, n))) for k in range(0, n, team_size)]
    processes = len(teams)

    def on_reply(sealed: Sealed) -> None:
        with arrived:
            of_step = replies.setdefault(sealed.step, {})
            of_step[sealed.sender] = json.loads(sealed.body)
            if len(of_step) == processes:  # wake the driver once per round, when the last process's reply is in
                arrived.notify_all()

    ports = [free_port() for _ in range(n)] if mesh else None
    with FlightBus(settings(prefix, read_flight_key(key_file), hub, True, ports), (STATION,), range(n)) as bus:
        bus.subscribe("action", on_reply)
        bus.join()
        env = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}
        mesh_arg = ",".join(map(str, ports)) if ports else "-"
        agents = [
            subprocess.Popen(
                [sys.executable, __file__, "--agent", ",".join(map(str, team)), str(n), prefix, str(key_file), hub]
                + [mesh_arg],
                env=env,
            )
            for team in teams
        ]
        try:
            if not bus.wait_for_members(range(n), 180.0, channel="ready"):
                raise RuntimeError(f"only {len(bus.members('ready')) - 1} of {n} agents ready")
            latencies, excluded = [], 0
            cpu_driver = 0.0
            wall_start = 0.0
            for step in range(warmup + rounds):
                if step == warmup:
                    cpu_driver, wall_start = time.process_time(), time.perf_counter()
                start = time.perf_counter()
                bus.put("pose", STATION, step, 0, json.dumps({"reset_cpu": step == warmup}).encode())
                with arrived:
                    if not arrived.wait_for(lambda step=step: len(replies.get(step, {})) == processes, 30.0):
                        raise RuntimeError(f"round {step}: {len(replies.get(step, {}))} of {processes} replies")
                if step >= warmup:
                    latencies.append((time.perf_counter() - start) * 1e3)
                    excluded += sum(1 for r in replies[step].values() if r["excluded"])
            wall = time.perf_counter() - wall_start
            cpu_driver = time.process_time() - cpu_driver
            stop = warmup + rounds
            bus.put("pose", STATION, stop, 0, json.dumps({"stop": True}).encode())
            with arrived:
                arrived.wait_for(lambda: len(replies.get(stop, {})) == processes, 30.0)
            # a process's CPU shared out over its team's members: CPU per agent, whatever the layout
            members = {team[0]: len(team) for team in teams}
            cpu_s = np.array([r["cpu_s"] / members[sender] for sender, r in replies.get(stop, {}).items()])
            cpu = cpu_s / wall
            rejected: dict[str, int] = {}
            for reply in replies.get(stop, {}).values():
                for reason, count in reply["rejected"].items():
                    rejected[reason] = rejected.get(reason, 0) + count
        finally:
            for agent in agents:
                try:
                    agent.wait(10)
                except subprocess.TimeoutExpired:
                    agent.kill()
    adjacency, _ = graph(n)
    payload = len(seal(bytes(32), prefix, 0, 0, 0, make_node(0, n).to_message(0).encode()))  # as sent
    delivered = int(adjacency.sum())
    return {
        "latency_ms": np.array(latencies),
        "published_per_s": n * rounds / wall,
        "delivered_per_s": delivered * rounds / wall,
        "bytes_per_s": delivered * payload * rounds / wall,
        "cpu_agent_mean": float(cpu.mean()) if cpu.size else float("nan"),
        "cpu_agent_max": float(cpu.max()) if cpu.size else float("nan"),
        "cpu_ms_per_round": 1e3 * float(cpu_s.mean()) / rounds if cpu.size else float("nan"),
        "cpu_driver": cpu_driver / wall,
        "excluded_rounds": excluded,
        "degree": delivered / n,
        "rejected": rejected,
        "processes": processes,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--agents", type=int, nargs="+", default=[3, 10, 30])
    parser.add_argument("--rounds", type=int, default=60)
    parser.add_argument("--warmup", type=int, default=5)
    parser.add_argument("--mesh", action="store_true", help="a full mesh of explicit endpoints instead of gossip")
    parser.add_argument(
        "--teams", type=int, nargs="+", default=[1], metavar="K", help="agents per process: each layout, same run"
    )
    parser.add_argument(
        "--agents-per-process", type=int, default=1, metavar="K", help="with --flight: teams of K agents per process"
    )
    parser.add_argument("--pipeline", type=int, metavar="N", help="the distributed step at N vehicles, no lab")
    parser.add_argument("--steps", type=int, default=25, help="with --pipeline: policy steps")
    parser.add_argument("--against", help="an earlier commit: its own bench on its own code, in the same run")
    parser.add_argument("--repeats", type=int, default=1, help="with --against: runs of each side, alternating")
    parser.add_argument("--flight", type=int, metavar="N", help="a distributed dry-run flight of N vehicles instead")
    parser.add_argument("--mission-s", type=float, default=4.0, help="with --flight: the mission's length")
    parser.add_argument("--step", action="store_true", help="an agent's step beside its rounds, at each --agents N")
    parser.add_argument("--policy", help="with --step: an exported policy instead of the classical controller")
    parser.add_argument(
        "--burst", type=int, nargs=2, metavar=("PUBLISHERS", "BYTES"), help="a receiver's cost per message in bursts"
    )
    parser.add_argument(
        "--floor", type=int, nargs=2, metavar=("SUBSCRIBERS", "BYTES"), help="Zenoh's own cost per message instead"
    )
    parser.add_argument(
        "--receive", action="store_true", help="only one agent's receive path (decode, validate, merge)"
    )
    parser.add_argument(
        "--merge", type=int, nargs="+", metavar="K", help="a team of K's merges in one call against one by one"
    )
    args = parser.parse_args()
    if args.step:
        print(f"uptime: {os.getloadavg()[0]:.2f} {os.getloadavg()[1]:.2f} {os.getloadavg()[2]:.2f} (1/5/15 min load)")
        for n in args.agents:
            ms = agent_step_ms(n, args.policy)
            every, own = ms["observation"] + ms["act"], ms["own_observation"] + ms["own_act"]
            print(
                f"agent step N={n}: maps {ms['maps']:.2f} ms; all {n} rows: observation {ms['observation']:.2f} ms, "
                f"policy {ms['act']:.2f} ms; own row: observation {ms['own_observation']:.2f} ms, policy "
                f"{ms['own_act']:.2f} ms; {every / own:.1f}x less CPU; own row bit-identical for "
                f"{ms['rows_equal']}/{n} agents"
            )
            if ms["act_batched"] is not None:
                print(
                    f"  the policy's {n} rows row by row (as a flight runs it) {ms['act']:.2f} ms, in one batch "
                    f"{ms['act_batched']:.2f} ms; batch against one row at a time: {batch_rounding(args.policy, n)}"
                )
        return
    if args.floor:
        floor(*args.floor)
        return
    if args.burst:
        burst(*args.burst)
        return
    if args.merge:
        print(f"uptime: {os.getloadavg()[0]:.2f} {os.getloadavg()[1]:.2f} {os.getloadavg()[2]:.2f} (1/5/15 min load)")
        for n in args.agents:
            for team_size in args.merge:
                alone, together, same = team_merge_ms(n, team_size)
                print(
                    f"merge N={n} team of {team_size}: one by one {alone:.2f} ms, merge_team {together:.2f} ms CPU a "
                    f"round ({alone / together:.2f}x), bit-identical {same}"
                )
        return
    if args.receive:
        for n in args.agents:
            degree, us = receive_us(n)
            print(f"receive N={n} degree {degree}: {us:.0f} us CPU a round")
        return
    if args.pipeline:
        print(f"uptime: {os.getloadavg()[0]:.2f} {os.getloadavg()[1]:.2f} {os.getloadavg()[2]:.2f} (1/5/15 min load)")
        for team_size in args.teams:
            pipeline_steps(args.pipeline, team_size, args.steps)
        return
    if args.flight:
        with tempfile.TemporaryDirectory() as folder:
            flight(args.flight, args.mission_s, Path(folder), args.agents_per_process)
        return
    if args.against:
        compare(args)
        return
    print(
        f"uptime: {os.getloadavg()[0]:.2f} {os.getloadavg()[1]:.2f} {os.getloadavg()[2]:.2f} (1/5/15 min load), "
        f"{os.cpu_count()} CPUs"
    )
    with tempfile.TemporaryDirectory() as folder:
        for n, team in ((n, team) for n in args.agents for team in args.teams):
            local = in_process_round_ms(n, args.rounds)
            remote = distributed(n, args.rounds, args.warmup, Path(folder), args.mesh, team)
            lat = remote["latency_ms"]
            processes = f"{remote['processes']} process{'es' if remote['processes'] > 1 else ''}"
            layout = "one agent per process" if team == 1 else f"{processes}, teams of {team}"
            print(
                f"N={n:3d} ({layout}; mean degree {remote['degree']:.1f}): round p50 {np.percentile(lat, 50):7.2f} ms "
                f"p99 {np.percentile(lat, 99):7.2f} ms | in-process p50 {np.percentile(local, 50):6.2f} ms "
                f"p99 {np.percentile(local, 99):6.2f} ms | ratio p50 "
                f"{np.percentile(lat, 50) / np.percentile(local, 50):5.1f}x"
            )
            print(
                f"        GP messages {remote['published_per_s']:8.0f}/s published, "
                f"{remote['delivered_per_s']:8.0f}/s delivered, {remote['bytes_per_s'] / 1e6:6.2f} MB/s delivered; "
                f"CPU per agent {remote['cpu_agent_mean']:.0%} mean, {remote['cpu_agent_max']:.0%} max "
                f"({remote['cpu_ms_per_round']:.2f} ms a round), driver {remote['cpu_driver']:.0%}; "
                f"rounds with an exclusion {remote['excluded_rounds']}, states refused "
                f"{remote['rejected'] or 'none'} (warm-up included)"
            )


if __name__ == "__main__":
    if len(sys.argv) > 1 and sys.argv[1] == "--burst-publisher":
        burst_publisher(sys.argv[2], int(sys.argv[3]), int(sys.argv[4]))
    elif len(sys.argv) > 1 and sys.argv[1] == "--burst-receiver":
        burst_receiver(sys.argv[2])
    elif len(sys.argv) > 1 and sys.argv[1] == "--floor-subscriber":
        floor_subscriber(sys.argv[2])
    elif len(sys.argv) > 1 and sys.argv[1] == "--agent":
        agent_main(
            [int(i) for i in sys.argv[2].split(",")],
            int(sys.argv[3]),
            sys.argv[4],
            Path(sys.argv[5]),
            sys.argv[6],
            None if sys.argv[7] == "-" else [int(p) for p in sys.argv[7].split(",")],
        )
    else:
        main()
