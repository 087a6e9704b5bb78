"""The keyboard map as data: which key issues which operator command.

A :class:`Binding` names a command of :data:`COMMANDS` and its argument (an axis and a sign, a hand,
a point). How far one press moves a target or steps a compliance is not in the key map but in
:class:`chip_vla.teleop.operator.TeleopConfig`, so one map serves every step size.

Key names are the character itself for printable keys, and ``up``, ``down``, ``left``, ``right``,
``pageup``, ``pagedown``, ``enter``, ``backspace``, ``tab``, ``space``, ``esc`` for the others
(:mod:`chip_vla.teleop.keyboard` produces these names).

The compliance keys are SONIC's (``g``/``h`` raise/lower the left hand's 1/k, ``b``/``v`` the
right's; its deploy steps 0.1 in its 1/k x 10 units, i.e. 0.01 m/N). Frames: translations and
rotations are about the **root (pelvis) frame** axes: x forward, y left, z up.
"""

from __future__ import annotations

from dataclasses import dataclass

from chip_vla.teleop.errors import UnknownKeyError

COMMANDS: tuple[str, ...] = (
    "select",  # arg: (point index 0 head, 1 left_wrist, 2 right_wrist,) or () to cycle
    "move",  # arg: (axis 0..2, sign): selected point along a root-frame axis, TeleopConfig.pos_step_m
    "rotate",  # arg: (axis 0..2, sign): selected point about a root-frame axis, TeleopConfig.rot_step_deg
    "hand_toggle",  # selected hand: open <-> closed
    "hand_step",  # arg: (sign,): selected hand closure by TeleopConfig.hand_step
    "compliance",  # arg: (hand 0 left / 1 right, sign): 1/k by TeleopConfig.compliance_step
    "base_velocity",  # arg: (component 0 vx / 1 vy / 2 yaw_rate, sign)
    "base_height",  # arg: (sign,): pelvis height command by TeleopConfig.height_step_m
    "base_stop",  # all base velocities to zero
    "episode_toggle",  # start a new episode (scene reset to the next seed) / stop and save it
    "episode_discard",  # drop the episode in progress
    "reset_scene",  # new seeded scene (only between episodes)
    "help",  # show the key map
    "quit",  # end the session (an episode in progress is discarded)
)


@dataclass(frozen=True)
class Binding:
    """One key: ``command`` (one of :data:`COMMANDS`) with ``arg``; ``help`` is shown in the key map."""

    key: str
    command: str
    arg: tuple[int, ...] = ()
    help: str = ""

    def __post_init__(self) -> None:
        if self.command not in COMMANDS:
            raise ValueError(f"Binding.command {self.command!r} is not a command; commands are: {', '.join(COMMANDS)}")
        if not self.key:
            raise ValueError("Binding.key must be a key name, got ''")


# (key, command, arg, help); grouped as the docs table shows them
_DEFAULT: tuple[tuple[str, str, tuple[int, ...], str], ...] = (
    ("1", "select", (0,), "select the head"),
    ("2", "select", (1,), "select the left wrist"),
    ("3", "select", (2,), "select the right wrist"),
    ("tab", "select", (), "cycle head / left wrist / right wrist"),
    ("w", "move", (0, +1), "selected point forward (+x)"),
    ("s", "move", (0, -1), "selected point back (-x)"),
    ("a", "move", (1, +1), "selected point left (+y)"),
    ("d", "move", (1, -1), "selected point right (-y)"),
    ("r", "move", (2, +1), "selected point up (+z)"),
    ("f", "move", (2, -1), "selected point down (-z)"),
    ("u", "rotate", (0, +1), "roll + (about root x)"),
    ("o", "rotate", (0, -1), "roll - (about root x)"),
    ("i", "rotate", (1, +1), "pitch + (about root y)"),
    ("k", "rotate", (1, -1), "pitch - (about root y)"),
    ("j", "rotate", (2, +1), "yaw + (about root z)"),
    ("l", "rotate", (2, -1), "yaw - (about root z)"),
    ("space", "hand_toggle", (), "selected hand: open <-> close"),
    ("c", "hand_step", (+1,), "selected hand: close a step"),
    ("x", "hand_step", (-1,), "selected hand: open a step"),
    ("g", "compliance", (0, +1), "left hand 1/k up (more compliant)"),
    ("h", "compliance", (0, -1), "left hand 1/k down (stiffer)"),
    ("b", "compliance", (1, +1), "right hand 1/k up (more compliant)"),
    ("v", "compliance", (1, -1), "right hand 1/k down (stiffer)"),
    ("up", "base_velocity", (0, +1), "walk: forward speed up"),
    ("down", "base_velocity", (0, -1), "walk: forward speed down"),
    ("left", "base_velocity", (2, +1), "turn left faster"),
    ("right", "base_velocity", (2, -1), "turn right faster"),
    ("n", "base_velocity", (1, +1), "side step left (+vy)"),
    ("m", "base_velocity", (1, -1), "side step right (-vy)"),
    ("0", "base_stop", (), "stop walking and turning"),
    ("=", "base_height", (+1,), "raise the pelvis"),
    ("-", "base_height", (-1,), "lower the pelvis (squat)"),
    ("enter", "episode_toggle", (), "start an episode / stop and save it"),
    ("backspace", "episode_discard", (), "discard the episode in progress"),
    ("t", "reset_scene", (), "reset the scene (to the next episode's seed), between episodes"),
    ("?", "help", (), "show this key map"),
    ("esc", "quit", (), "quit (an episode in progress is discarded)"),
)


class KeyMap:
    """Key name -> :class:`Binding`."""

    def __init__(self, bindings: tuple[Binding, ...] | list[Binding]) -> None:
        self.bindings: dict[str, Binding] = {}
        for b in bindings:
            if b.key in self.bindings:
                raise ValueError(f"key {b.key!r} is bound twice ({self.bindings[b.key].command}, {b.command})")
            self.bindings[b.key] = b

    def lookup(self, key: str) -> Binding:
        """The binding of ``key``; :class:`UnknownKeyError` (listing the keys) when it has none."""
        try:
            return self.bindings[key]
        except KeyError:
            raise UnknownKeyError(key, list(self.bindings)) from None

    def key_for(self, command: str, arg: tuple[int, ...] = ()) -> str:
        """The key bound to ``command`` with ``arg`` (for tests and help texts)."""
        for b in self.bindings.values():
            if b.command == command and b.arg == tuple(arg):
                return b.key
        raise KeyError(f"no key is bound to {command}{tuple(arg)}")

    def describe(self) -> str:
        """The key map as aligned text lines (``key  help``)."""
        w = max(len(k) for k in self.bindings)
        return "\n".join(f"{k:<{w}}  {b.help}" for k, b in self.bindings.items())

    def markdown(self) -> str:
        """The key map as a Markdown table (docs/teleop.md holds a copy)."""
        rows = ["| key | does |", "|---|---|"]
        rows += [f"| `{k}` | {b.help} |" for k, b in self.bindings.items()]
        return "\n".join(rows)


def default_keymap() -> KeyMap:
    """The map of docs/teleop.md."""
    return KeyMap([Binding(k, c, a, h) for k, c, a, h in _DEFAULT])
