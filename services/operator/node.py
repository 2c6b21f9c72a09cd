"""Operator node (simulated plant only): PlantState at each chain tick -> HandCommand.

The operator feels the plant's ground-truth contact force and sees the tool point (both in
``PlantState.truth``); each reaction of a reactive operator is logged on stderr. It grips the
handle only once the force sensor has tared: it watches the sensor's samples until then and
stops receiving them once the tare is done (a restarted plant's new run starts it again). A
hand command says where the hand is one chain period later (its ``time``); the plant moves the
anchor along the hand's velocity in between. When the arm is braked under the hand (the
state's brake bit) it lets go and grips again, as a person would (``regrip`` in the scenario).

A person on the web pendant (``pendant/hand``, simulation only: only this simulated operator
takes it) takes the hand over from the scenario with their first HandTarget and keeps it for
the rest of the run (:class:`~services.operator.core.PendantHand`): the mouse button is the
enabling switch, the drag moves the anchor; when the pendant goes silent the hand lets go.

The hand command is built from the core's output without validating it again
(:func:`services.common.reply.reply`, with the run's epoch, so publishing copies nothing): the
core clamps the anchor to where a HandCommand can say it is, and the plant validates the
message on decode.
"""

from __future__ import annotations

from contracts import ForceSample, HandCommand
from services.common.reply import reply
from services.common.robot import fk2
from services.operator.core import DEFAULT_SCENARIO, Operator, PendantHand, load_scenario, resolve_scenario
from services.runtime.node import Node
from services.runtime.options import ServiceOptions


def serve(node: Node, opts: ServiceOptions) -> None:
    """Serve until shut down."""
    rates = node.deploy.deploy.rates
    every, period = rates.chain_every, rates.chain_period
    chain_wait = node.deploy.deploy.timeouts.chain_wait  # s of wall time a lockstep tick waits for its sample
    scenario = load_scenario(resolve_scenario(opts.scenario) if opts.scenario else DEFAULT_SCENARIO)
    l1, l2 = node.robot.links[0].length, node.robot.links[1].length
    op = Operator(scenario, (l1, l2))
    node.log(f"scenario {scenario.name} ({scenario.behaviour}, {len(op.moves)} moves)")
    state = node.input("plant/state/chain")
    force = node.input("sensor/force", keep=8)
    targets = node.input("pendant/hand", keep=4)
    person = PendantHand()
    tared = False
    reported = released = 0
    runs = node.new_runs
    while node.running:
        st = node.next(state, 0.1, latest=node.realtime)
        if st is None:
            continue
        if node.new_runs != runs:  # the plant restarted: the scenario begins again, after a tare
            runs, tared, reported, released = node.new_runs, False, 0, 0
            op, person = Operator(scenario, (l1, l2)), PendantHand()
            node.resume(force)
        if not tared:  # deterministic in lockstep: decide on the previous tick's sample (or a later one)
            prev = st.seq - every

            def sample(prev: int = prev) -> ForceSample | None:
                newest = force.newest
                return force.get(prev) or (newest if newest is not None and newest.seq >= prev else None)

            if not node.realtime and prev >= 0:
                node.wait(lambda: sample() is not None, chain_wait)
            f = sample() if not node.realtime else force.newest
            tared = f is not None and not f.taring
            if tared:  # the samples say nothing more to the operator this run: stop receiving them
                node.pause(force)
        if st.truth is not None:
            tool, felt = st.truth.ee, st.truth.contact_force
        else:
            tool, felt = fk2(st.q[0], st.q[1], l1, l2), (0.0, 0.0)
        target = targets.newest
        if target is None:
            out = op.step(st.time + period, tool, felt, ready=tared, braked=st.status.brake)
        else:  # the pendant has the hand: the scenario is over
            if not person.gripping and target.engaged and tared:
                node.log(f"t={st.time:.3f} s the pendant grips the handle at ({tool[0]:.3f}, {tool[1]:.3f}) m")
            out = person.step(st.time + period, tool, target.target, target.engaged and tared, target.time + period)
        hand = reply(
            HandCommand,
            node.run.epoch,
            st,
            period,
            anchor=out.anchor,
            anchor_velocity=out.velocity,
            engaged=out.engaged,
        )
        node.publish("operator/hand", hand)
        for r in op.reactions[reported:]:
            node.log(f"t={r.t:.3f} s move {r.move}: {r.reason}: backing off at ({r.tool[0]:.3f}, {r.tool[1]:.3f}) m")
        reported = len(op.reactions)
        if len(op.releases) > released:
            released = len(op.releases)
            node.log(
                f"t={op.releases[-1]:.3f} s: the arm is braked: letting go of the enabling switch to press it again"
            )
