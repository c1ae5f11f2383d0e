"""Export warnings: one line per distinct problem, with the objects it affects.

The engine shows them once per render through `RenderEngine.report`; the same problem met on many
objects is one line ("... (3 objects)"), and the same approximation in many materials (every
default Principled BSDF lacks the specular layer) is one line naming them, never a flood.
"""

from __future__ import annotations

# A line names at most this many materials, then says how many more.
NAMED_MATERIALS = 3


class ExportWarnings:
    """Collects distinct warning messages in the order they were first met."""

    def __init__(self) -> None:
        # message -> objects; or ("material note", note) -> {material name: objects}
        self._users: dict = {}

    def add(self, message: str, user: str | None = None) -> None:
        """Record `message`; `user` (an object name) counts towards its "(N objects)" suffix."""
        users = self._users.setdefault(message, set())
        if user is not None:
            users.add(user)

    def add_material_note(self, note: str, material: str, user: str) -> None:
        """Record that `material`, used by object `user`, has this approximation."""
        materials = self._users.setdefault(("material note", note), {})
        materials.setdefault(material, set()).add(user)

    def lines(self) -> list[str]:
        out = []
        for key, users in self._users.items():
            if isinstance(key, tuple):
                note, materials = key[1], users
                users = set().union(*materials.values())
                key = f"{_materials(list(materials))}: {note}"
            out.append(key + _objects(users))
        return out

    def __len__(self) -> int:
        return len(self._users)


def _materials(names: list[str]) -> str:
    if len(names) == 1:
        return f"Material '{names[0]}'"
    named = ", ".join(f"'{n}'" for n in names[:NAMED_MATERIALS])
    more = len(names) - NAMED_MATERIALS
    return f"Materials {named}" + (f" and {more} more" if more > 0 else "")


def _objects(users: set[str]) -> str:
    if len(users) == 1:
        return f" (object '{next(iter(users))}')"
    return f" ({len(users)} objects)" if users else ""
