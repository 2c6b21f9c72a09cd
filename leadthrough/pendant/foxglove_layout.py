"""The Foxglove layout in ``docs/foxglove-layout.json``: the same view of the live bridge
(``leadthrough foxglove``) and of a recorded MCAP (same topics, same schemas).

Built with foxglove-sdk's layout types; ``python -m leadthrough.pendant.foxglove_layout [ROBOT]``
prints it (a test checks the file in docs/ is what this makes).
"""

from __future__ import annotations

import json
import sys

import foxglove.layouts as fl

LAYOUT_FILE = "docs/foxglove-layout.json"


def _topic(root: str, key: str) -> str:
    """A Foxglove message path's topic part: quoted, since our topic names have no leading slash."""
    return f'"{root}/{key}"'


def _column(*panels: fl.BasePanel) -> fl.SplitContainer:
    """Panels one above the other, equal heights."""
    return fl.SplitContainer(direction="column", items=[fl.SplitItem(content=p) for p in panels])


def layout(robot: str = "fum_scara") -> str:
    """The layout for robot ``robot`` as JSON text (indented, stable)."""
    r = f"leadthrough/{robot}"
    state, damping, force, setpoint = (
        _topic(r, "plant/state"),
        _topic(r, "supervisor/damping"),
        _topic(r, "sensor/force"),
        _topic(r, "setpoint"),
    )

    def plot(title: str, series: list[tuple[str, str]], y: str) -> fl.PlotPanel:
        return fl.PlotPanel(
            title=title,
            config=fl.PlotConfig(
                paths=[fl.PlotSeries(value=v, label=lab, enabled=True) for v, lab in series],
                y_axis_label=y,
                show_legend=True,
                legend_display="top",  # above the plot, never over the data
                time_window_mode="sliding",
                following_view_width=20.0,
            ),
        )

    kappa = plot("dexterity", [(f"{damping}.kappa", "κ")], "κ [-]")
    b_c = plot("Cartesian damping", [(f"{damping}.b_c", "B_c")], "N·s/m")
    b_j = plot("joint damping", [(f"{damping}.b_j[0]", "B_j1"), (f"{damping}.b_j[1]", "B_j2")], "N·m·s/rad")
    joints = plot(
        "joints",
        [
            (f"{state}.q[0]", "q1"),
            (f"{state}.q[1]", "q2"),
            (f"{setpoint}.q_des[0]", "q1 setpoint"),
            (f"{setpoint}.q_des[1]", "q2 setpoint"),
        ],
        "rad",
    )
    forces = plot("handle force (base frame)", [(f"{force}.force[0]", "F_x"), (f"{force}.force[1]", "F_y")], "N")
    gauge = fl.GaugePanel(
        title="κ",
        config=fl.GaugeConfig(path=f"{damping}.kappa", min_value=0.0, max_value=0.5, color_map="red-yellow-green"),
    )
    zones = fl.StateTransitionsPanel(
        title="zones and switch",
        config=fl.StateTransitionsConfig(
            paths=[
                fl.StateTransitionsSeries(value=f"{damping}.singular_zone", label="singular zone"),
                fl.StateTransitionsSeries(value=f"{damping}.joint_zones[0]", label="joint 1 zone"),
                fl.StateTransitionsSeries(value=f"{damping}.joint_zones[1]", label="joint 2 zone"),
                fl.StateTransitionsSeries(value=f"{state}.status.enabling", label="enabling switch"),
                fl.StateTransitionsSeries(value=f"{state}.status.brake", label="brake"),
            ],
            show_legend=True,
        ),
    )
    events = fl.RawMessagesPanel(
        title="plant events", config=fl.RawMessagesConfig(topic_path=_topic(r, "events/plant"))
    )
    supervisor_events = fl.RawMessagesPanel(
        title="zone events", config=fl.RawMessagesConfig(topic_path=_topic(r, "events/supervisor"))
    )
    content = fl.SplitContainer(
        direction="row",
        items=[
            fl.SplitItem(proportion=2, content=_column(kappa, b_c, b_j)),
            fl.SplitItem(proportion=2, content=_column(joints, forces, zones)),
            fl.SplitItem(proportion=1, content=_column(gauge, supervisor_events, events)),
        ],
    )
    text = fl.Layout(content=content).to_json()
    return json.dumps(json.loads(text), indent=2, ensure_ascii=False) + "\n"


if __name__ == "__main__":
    sys.stdout.write(layout(*sys.argv[1:2]))
