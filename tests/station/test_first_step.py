"""The mission's first policy step pays nothing a process's or a flight's first step used to: the flight plans on one
BLAS thread, and a throwaway step before the go/no-go builds what only a first step builds, without changing what
the flight plans (docs/flight-operations.md §8)."""

from __future__ import annotations

import dataclasses
import hashlib

import numpy as np
from threadpoolctl import threadpool_info, threadpool_limits

from cfswarm.consensus.gp import _upper_triangle, grid_projector
from cfswarm.deploy.config import default_dry_run_config_path, load_config
from cfswarm.deploy.station.loop import Seeds
from cfswarm.deploy.station.planner import PolicyPipeline, StepInputs
from cfswarm.deploy.station.runner import make_policy, one_blas_thread, warm_up_policy
from cfswarm.policy.baselines import _kernel_spectrum

FIRST_STEP_CACHES = (grid_projector, _kernel_spectrum, _upper_triangle)  # built by a process's first step


def _flight_steps(cfg, seeds: Seeds, steps: int = 3) -> str:
    """A digest of the GP states and actions the station's pipeline plans for the first `steps` steps."""
    policy, environment = make_policy(cfg, seeds.policy)
    policy.reset(seeds.policy)  # as the Station does
    pipeline = PolicyPipeline(cfg, policy, environment, seeds.sensor)
    n = len(cfg.vehicles)
    positions = np.linspace(-0.5, 0.5, 2 * n).reshape(n, 2)
    velocities = np.zeros((n, 2))
    digest = hashlib.sha256()
    for step in range(steps):
        plan = pipeline.plan(StepInputs(step, step * 200_000_000, positions, np.ones(n, dtype=bool), velocities))
        for array in (plan.beliefs.matrices, plan.beliefs.vectors, plan.actions):
            digest.update(np.ascontiguousarray(array).tobytes())
        velocities = 0.05 * np.nan_to_num(plan.actions)
        positions = positions + velocities
    return digest.hexdigest()


def test_the_warm_up_builds_what_a_first_step_builds_and_changes_nothing_the_flight_plans():
    cfg = load_config(default_dry_run_config_path())
    seeds = Seeds.from_mission_seed(cfg.mission.seed)
    for cache in FIRST_STEP_CACHES:
        cache.cache_clear()
    cold = _flight_steps(cfg, seeds)  # a process's first flight, as it flew before the warm-up
    for cache in FIRST_STEP_CACHES:
        cache.cache_clear()
    event = warm_up_policy(cfg, seeds)
    assert event is not None and event.startswith("policy warm-up: one throwaway step of 3 agents (classical) in ")
    built = [cache.cache_info().misses for cache in FIRST_STEP_CACHES]
    assert all(built), "the warm-up's step built the first-step caches"
    assert _flight_steps(cfg, seeds) == cold, "the flight plans bit for bit what it planned without the warm-up"
    assert [cache.cache_info().misses for cache in FIRST_STEP_CACHES] == built, "and its first step builds nothing"


def test_a_distributed_flight_leaves_the_warm_up_to_its_agents():
    cfg = load_config(default_dry_run_config_path())
    cfg = dataclasses.replace(cfg, distribution=dataclasses.replace(cfg.distribution, mode="zenoh"))
    assert warm_up_policy(cfg, Seeds.from_mission_seed(0)) is None


def test_the_flight_plans_on_one_blas_thread_and_gives_the_others_back():
    def blas_threads() -> list[int]:
        return [pool["num_threads"] for pool in threadpool_info() if pool["user_api"] == "blas"]

    with threadpool_limits(limits=2, user_api="blas"):  # as `cfswarm fly` starts on 2 cores (make test sets 1)
        before = blas_threads()
        assert before and set(before) == {2}, before
        assert one_blas_thread(blas_threads)() == [1] * len(before)
        assert blas_threads() == before
