"""Takes: every bake is a named take in the NLA of each datablock it animates.

A take is one NLA track per animated datablock (the object for bones, object rotation and custom
properties; the mesh's shape-key datablock for shape keys), named after the take, holding one strip
of the same name with the take's action (its slot set on the strip). The newest take is active: its
track is solo (starred), so it alone plays, and its action is the datablock's active action (what the
Graph Editor shows). Switching takes is starring another track (or ``use``), comparing is toggling the
stars, blending is un-starring and setting the strips' influence / blend mode (clear the active action
first: it is evaluated on top of the NLA when no track is solo).

Default take names are the clip and the date and time (``obama 2025-06-01 14:03:22``); a name the
datablock already has gets `` (2)``, `` (3)``, ... unless the take replaces it. ``TakeLog`` places the
takes once a bake has written every key and undoes exactly what it did (tracks added, solo flags and
active track changed), so a cancelled or failed bake leaves the NLA as it was; a replaced take's track
and action are removed only when everything else is in place.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import bpy

TAKE_PROP = "mimic_take"    # custom property on a take's action: the take's name


def default_name(clip: str, when: float | None = None) -> str:
    """``clip`` and the local date and time, e.g. ``obama 2025-06-01 14:03:22``."""
    return f"{clip} {time.strftime('%Y-%m-%d %H:%M:%S', time.localtime(when))}"


def action_name(clip: str, label: str, take: str) -> str:
    """A take's action: clip, what it animates, take (``obama_koala_shapes 2025-06-01 14:03:22`` for
    the default take ``obama 2025-06-01 14:03:22``; ``obama_koala_shapes Take 2`` for ``Take 2``)."""
    rest = take[len(clip):] if take.startswith(clip + " ") else " " + take
    return f"{clip}_{label}{rest}"


def _take_of(track) -> str | None:
    for strip in track.strips:
        if strip.action is not None and TAKE_PROP in strip.action:
            return track.name
    return None


def take_tracks(owner) -> list:
    """The datablock's NLA tracks that hold a Mimic take (bottom to top)."""
    ad = owner.animation_data
    return [t for t in ad.nla_tracks if _take_of(t) is not None] if ad is not None else []


def names(owner) -> list[str]:
    """The datablock's take names, oldest (bottom track) first."""
    return [t.name for t in take_tracks(owner)]


def find(owner, name: str):
    """The (topmost) take track called ``name``, or None."""
    found = [t for t in take_tracks(owner) if t.name == name]
    return found[-1] if found else None


def current(owner) -> str | None:
    """The datablock's current take: the one its active action belongs to, else its solo take track."""
    ad = owner.animation_data
    if ad is None:
        return None
    if ad.action is not None and TAKE_PROP in ad.action and find(owner, ad.action[TAKE_PROP]) is not None:
        return str(ad.action[TAKE_PROP])
    solo = [t for t in take_tracks(owner) if t.is_solo]
    return solo[0].name if solo else None


def unique(owner, name: str) -> str:
    taken = set(names(owner))
    if name not in taken:
        return name
    n = 2
    while f"{name} ({n})" in taken:
        n += 1
    return f"{name} ({n})"


def use(owner, name: str) -> bool:
    """Make take ``name`` the datablock's active take (solo track, active action and slot); False if absent."""
    track = find(owner, name)
    if track is None:
        return False
    ad = owner.animation_data
    strip = track.strips[0]
    track.is_solo = True
    ad.nla_tracks.active = track
    ad.action = strip.action
    slot = getattr(strip, "action_slot", None)
    if slot is not None and hasattr(ad, "action_slot"):
        ad.action_slot = slot
    return True


def snapshot(owner) -> dict:
    """The datablock's NLA and active action as plain data (to compare before / after)."""
    ad = owner.animation_data
    if ad is None:
        return {}
    tracks = []
    for t in ad.nla_tracks:
        tracks.append((t.name, t.is_solo, t.mute, t.lock, [
            (s.name, s.action.name if s.action else None, round(s.frame_start, 4), round(s.frame_end, 4),
             round(s.influence, 4), s.blend_type, s.mute,
             getattr(getattr(s, "action_slot", None), "identifier", None)) for s in t.strips]))
    active = ad.nla_tracks.active
    slot = getattr(ad, "action_slot", None)
    return {"action": ad.action.name if ad.action else None, "slot": slot.identifier if slot else None,
            "tracks": tracks, "active": active.name if active else None, "use_nla": ad.use_nla}


@dataclass
class TakeLog:
    """The NLA changes of one bake: placed by ``place``, finished by ``finish``, undone by ``revert``."""
    created: list = field(default_factory=list)     # (owner, track) added
    saved: list = field(default_factory=list)       # (owner, [(track, was solo)], previously active track)
    replaced: list = field(default_factory=list)    # (owner, old track, new track, new strip, name)
    names: dict = field(default_factory=dict)       # (id type, datablock name) -> take name used

    def _remember(self, owner) -> None:
        if any(o == owner for o, _, _ in self.saved):
            return
        ad = owner.animation_data
        self.saved.append((owner, [(t, t.is_solo) for t in ad.nla_tracks], ad.nla_tracks.active))

    def place(self, owner, action, slot, take: str | None, replace: bool, fallback: str) -> str:
        """Add the take holding ``action`` to ``owner``'s NLA (solo, active); returns its name.

        ``take`` None with ``replace``: the datablock's current take; a missing one adds a new take
        named ``fallback``. A replaced track stays until ``finish`` (the new one sits just above it)."""
        ad = owner.animation_data
        self._remember(owner)
        name = take or (current(owner) if replace else None) or fallback
        old = find(owner, name) if replace else None
        if old is None:
            name = unique(owner, name)
        action[TAKE_PROP] = name
        track = ad.nla_tracks.new(prev=old) if old is not None else ad.nla_tracks.new()
        self.created.append((owner, track))
        track.name = name
        start = float(action.frame_range[0])
        strip = track.strips.new(name, int(math.floor(start)), action)
        if start != math.floor(start) and hasattr(strip, "frame_start_ui"):
            strip.frame_start_ui = start
        if slot is not None and hasattr(strip, "action_slot"):
            strip.action_slot = slot
        track.is_solo = True
        ad.nla_tracks.active = track
        if old is not None:
            self.replaced.append((owner, old, track, strip, name))
        self.names[(owner.id_type, owner.name)] = name
        return name

    def finish(self) -> None:
        """Remove the replaced takes' tracks (and their actions, now unused); name the new strips."""
        for owner, old, track, strip, name in self.replaced:
            actions = [s.action for s in old.strips if s.action is not None]
            owner.animation_data.nla_tracks.remove(old)
            strip.name = name
            for action in actions:
                if action.users == 0 and TAKE_PROP in action and action.name in bpy.data.actions:
                    bpy.data.actions.remove(action)
        self.replaced.clear()

    def revert(self) -> None:
        """Undo ``place``: the added tracks go, the solo flags and active track are as before."""
        for owner, track in reversed(self.created):
            ad = owner.animation_data
            if ad is not None:
                track.is_solo = False
                ad.nla_tracks.remove(track)
        for owner, flags, active in self.saved:
            ad = owner.animation_data
            for track, solo in flags:
                if not solo:
                    track.is_solo = False
            for track, solo in flags:
                if solo:
                    track.is_solo = True
            ad.nla_tracks.active = active
        self.created.clear()
        self.saved.clear()
        self.replaced.clear()
        self.names.clear()
