"""Leave policies on a stimulus the trial shares: response thresholds (docs/model.md sec. 6).

Under ``algorithm=threshold`` a resting robot does not leave with a probability P1 of its own:
it responds to the nest's energy deficit, a stimulus every robot of its trial shares. A *leave
policy* decides, at each control step, which resting robots leave::

    policy(robot, nest, u, steepness) -> (R,) bool, True: the robot leaves now

``robot`` (``Robot``) holds the resting robots' own state and ``nest`` (``Nest``) the state of
each one's trial, as (R,) arrays, one entry per resting robot; ``u`` is one uniform in [0, 1)
per robot (the draw the P1 algorithms use for leaving) and ``steepness`` the value of
``algorithm.threshold.steepness`` (one per robot). Arguments are left unchanged.

Shipped policies (``algorithm.threshold.response``):

- ``step`` (Krieger & Billeter 2000): leave while the deficit exceeds the robot's threshold.
- ``sigmoid`` (Theraulaz, Bonabeau & Deneubourg 1998): leave with probability
  s^n / (s^n + theta^n) per control step.

A user's policy is any function with the signature above, selected by its import path,
``package.module:function`` (docs/extending.md). The robot's per-robot state is its threshold:
drawn at the start, learnt with ``algorithm.threshold.learn`` (``learn``), recorded in the robots,
events and trajectories tables and replayable from the event log (``replay_thresholds``).

This module imports numpy only: the pipelines use it without importing the simulator.
"""
from __future__ import annotations

from typing import Callable, NamedTuple

import numpy as np

from .rules import lookup


class Robot(NamedTuple):
    """The own state of each resting robot a policy decides for, (R,) arrays."""

    threshold: np.ndarray     # its response threshold (energy deficit)
    capability: np.ndarray    # (R, 2) its pick-up success probability per object type
    trips: np.ndarray         # leaves so far
    successes: np.ndarray     # deliveries so far
    failures: np.ndarray      # search time-outs so far


class Nest(NamedTuple):
    """The state of each resting robot's trial, shared by all its robots, (R,) arrays."""

    energy: np.ndarray        # the nest's energy E at the start of the step
    stimulus: np.ndarray      # its deficit, max(0, nest.energy_initial - E) (``stimulus``)
    robots_out: np.ndarray    # robots of the trial out of the nest (searching or returning)
    delivered: np.ndarray     # objects delivered in the trial so far
    n_robots: np.ndarray      # robots in the trial
    time: np.ndarray          # seconds since the start of the trial


Policy = Callable[[Robot, Nest, np.ndarray, np.ndarray], np.ndarray]


def stimulus(energy, reference):
    """The nest's energy deficit below ``reference`` (``nest.energy_initial``), never negative."""
    return np.maximum(0.0, np.subtract(reference, energy))


def response_probability(s, theta, n):
    """s^n / (s^n + theta^n): 0 without stimulus (s = 0), 1 for a zero threshold under stimulus.

    Computed as 1 / (1 + (theta / s)^n), which neither overflows nor divides zero by zero.
    """
    s, theta = np.asarray(s, float), np.asarray(theta, float)
    with np.errstate(divide="ignore", over="ignore", invalid="ignore"):
        p = 1.0 / (1.0 + np.power(theta / s, n))
    return np.where(s > 0, np.where(theta > 0, p, 1.0), 0.0)


def step(robot: Robot, nest: Nest, u, steepness):
    """Krieger & Billeter (2000): leave while the deficit exceeds the threshold (at it: stay)."""
    return nest.stimulus > robot.threshold


def sigmoid(robot: Robot, nest: Nest, u, steepness):
    """Theraulaz et al. (1998): leave with probability s^n / (s^n + theta^n) per control step."""
    return u < response_probability(nest.stimulus, robot.threshold, steepness)


POLICIES: dict[str, Policy] = {"step": step, "sigmoid": sigmoid}


def get(name: str) -> Policy:
    """The leave policy called ``name``: a shipped one, or ``package.module:function``.

    Raises:
        LookupError: naming what is valid.
    """
    return lookup(name, POLICIES, "leave policy", 4)


def learn(theta, out, dt, xi, phi, lo, hi):
    """Theraulaz et al. (1998): the threshold falls by ``xi`` per second out (doing the task) and
    rises by ``phi`` per second resting, within [lo, hi]; one control step of ``dt`` seconds.

    Args:
        out: bool, the robot is out of the nest at the end of the step.
    """
    return np.clip(theta + np.where(out, -xi, phi) * dt, lo, hi)


def replay_thresholds(theta0, out_steps, dt, xi, phi, lo, hi):
    """The threshold after each step of a sequence (``out_steps``: bool per step 1, 2, ...,
    whether the robot was out at the step's end), from the initial value: ``learn`` one step at
    a time on 0-d arrays, the values the simulator computes for one robot, bit for bit.

    Returns:
        list of float, the threshold after each step.
    """
    theta, out = np.float64(theta0), []
    for o in out_steps:
        theta = learn(theta, np.bool_(o), dt, xi, phi, lo, hi)
        out.append(float(theta))
    return out
