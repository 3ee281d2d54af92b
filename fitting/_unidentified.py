"""What the images do not determine, said once per material.

A fit that frees every material of a scene (`kd,ks,shininess` on the Cornell box: 8
materials, 56 scalars) typically leaves the specular colour and shininess of each
material whose highlight no pixel shows undetermined: per colour channel, and again as
each weak combination of them, a list of some 40 entries. `by_material` folds the entries
of per-material values (`materials.NAME.FIELD[c]`) into one per material, each value
named once ("materials.floor: specular, shininess (its highlight is not seen)"), and
keeps only the combinations that name a value not already listed. Entries of other
parameters (a scene of one material, lights) are left as they are.
"""

from __future__ import annotations

import re

_NAME = re.compile(r"^(materials\..+)\.(ambient|diffuse|specular|emission|shininess)(?:\[([rgb])\])?$")


def _split(component: str):
    """'materials.floor.specular[r]' -> ('materials.floor', 'specular', 'r'); None for a
    name that is not a per-material value ('material.diffuse[r]', 'lights[0]...')."""
    m = _NAME.match(component)
    return (m.group(1), m.group(2), m.group(3) or "") if m else None


def _fields(material: str, components: list[str], free: dict) -> list[str]:
    """The fields of `material` the components name: a colour by its field alone when all
    its free channels are named, else with the channels ('specular[r,b]')."""
    named: dict = {}
    for c in components:
        _, field, channel = _split(c)
        named.setdefault(field, []).append(channel)
    out = []
    for field, channels in named.items():
        every = free[material][field]
        out.append(field if sorted(channels) == sorted(every) else f"{field}[{','.join(sorted(channels))}]")
    return out


def by_material(unidentified: list[str], names: list[str], seen: list[bool]) -> list[str]:
    """`identifiability`'s list with per-material entries grouped (see the module).

    unidentified: single components and "a ~ b" combinations, as found.
    names: every free scalar's name, in order; seen: whether any residual depends on it.
    Returns the entries of other parameters unchanged and first, then one entry per
    material in the scene's parameter order, then the remaining combinations.
    """
    free: dict = {}
    for n in names:
        parts = _split(n)
        if parts is not None:
            free.setdefault(parts[0], {}).setdefault(parts[1], []).append(parts[2])
    if not free:
        return list(unidentified)
    unseen = {n for n, s in zip(names, seen) if not s}
    single = [u for u in unidentified if " ~ " not in u]
    listed = set(single)
    out = [u for u in single if _split(u) is None]
    for material in free:
        mine = [u for u in single if _split(u) is not None and _split(u)[0] == material]
        if not mine:
            continue
        fields = _fields(material, mine, free)
        kinds = {_split(u)[1] for u in mine}
        if all(n in unseen for n in mine):
            reason = " (no fitted pixel depends on " + ("it)" if len(mine) == 1 else "them)")
        elif {"specular", "shininess"} <= kinds:
            reason = " (its highlight is not seen)"
        else:
            reason = ""
        out.append(f"{material}: {', '.join(fields)}{reason}")
    # A combination of values all named above says nothing more; of the rest, one per set
    # of members, and none whose members another combination already covers.
    combos, sets = [], []
    for u in unidentified:
        if " ~ " not in u:
            continue
        members = frozenset(u.split(" ~ "))
        if members <= listed or members in sets:
            continue
        combos.append(u)
        sets.append(members)
    kept = [(u, m) for u, m in zip(combos, sets) if not any(m < other for other in sets)]
    for u, members in kept:
        parts = [_split(c) for c in u.split(" ~ ")]
        if all(p is not None for p in parts) and len({p[0] for p in parts}) == 1:
            u = f"{parts[0][0]}: " + " ~ ".join(f"{p[1]}[{p[2]}]" if p[2] else p[1] for p in parts)
        out.append(u)
    return out
