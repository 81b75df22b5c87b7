"""Observation spaces: what an agent checkpoint was trained on, and what a source announces.

A checkpoint records ``observation_space`` (e.g. ``"text:minilm-l6-v2"``); sim_node and
map_bridge_node announce theirs in every Instruction's ``feature_space``; agent_node refuses
an episode whose space differs (no torch here, so the simulator and the bridge import it cheaply).
"""

from __future__ import annotations

TEXT_SPACE = "text"  # views and objects are sentence embeddings of their descriptions / names
IMAGE_SPACE = "image"  # views are image embeddings of camera frames (e.g. CLIP), objects their names in the same space


OBSERVATIONS_JOINER = "+"  # "text:minilm-l6-v2+sightline:8": the encoder's space, then the observation model
DEFAULT_OBSERVATIONS = "bbox"  # navq_core.observations.BBOX (not imported: this module stays light); left out of the tag


def observation_space(kind: str, encoder_name: str, observations: str = DEFAULT_OBSERVATIONS) -> str:
    """The observation-space tag a checkpoint records and an Instruction announces, e.g.
    "text:minilm-l6-v2" (REVERIE's bbox views, the synthetic houses, a detector's labels) or
    "text:minilm-l6-v2+sightline:8" (navq_core.observations: the sightline model, 8 m)."""
    if kind not in (TEXT_SPACE, IMAGE_SPACE):
        raise ValueError(f"observation space kind must be {TEXT_SPACE!r} or {IMAGE_SPACE!r}, got {kind!r}")
    tag = f"{kind}:{encoder_name}"
    return tag if observations in ("", DEFAULT_OBSERVATIONS) else f"{tag}{OBSERVATIONS_JOINER}{observations}"


IMAGE_BESIDE_TEXT = "|"  # "image:duet:vit-b16-imagenet:768|text:minilm-l6-v2+sightline:8": image rows, then the text space beside them


def image_space(image_observations: str, text_space: str) -> str:
    """The tag of an image agent with a text Q-space: its image rows' model (e.g.
    "duet:vit-b16-imagenet:768", navq_core.observations.duet) and the text space of its view texts."""
    return f"{IMAGE_SPACE}:{image_observations}{IMAGE_BESIDE_TEXT}{text_space}"


def same_space(announced: str, expected: str) -> bool:
    """Does a source's announced space match the checkpoint's? (A bare encoder name is a text space.)"""
    if not announced.startswith((f"{TEXT_SPACE}:", f"{IMAGE_SPACE}:")):
        announced = observation_space(TEXT_SPACE, announced)
    return announced == expected


def _image_rows(space: str) -> tuple[str, int] | None:
    """(view model, width) of an image agent's space tag ("image:duet:<model>:<width>|..."), else None."""
    from navq_core.errors import NavqInputError
    from navq_core.observations.duet import parse_image_record  # (here: this module stays light)

    head, beside, _ = space.partition(IMAGE_BESIDE_TEXT)
    if not beside or not head.startswith(f"{IMAGE_SPACE}:"):
        return None
    try:
        return parse_image_record(head.removeprefix(f"{IMAGE_SPACE}:"), space)
    except NavqInputError:
        return None


def space_mismatch(announced: str, expected: str) -> str:
    """Why a source's space is not a checkpoint's, in one clause: both tags, and for two image
    agents' spaces which image model and width the checkpoint needs."""
    why = f"the observations are in space {announced}, this checkpoint was trained in {expected}"
    mine, theirs = _image_rows(expected), _image_rows(announced)
    if mine and theirs and mine != theirs:
        from navq_core.observations.duet import open_clip_model

        clip = open_clip_model(mine[0])
        how = f" (open_clip {clip}: map_bridge_node clip.model)" if clip else ""
        return f"{why}: it needs {mine[1]}-d rows of {mine[0]}{how}, the source sends {theirs[1]}-d rows of {theirs[0]}"
    return why
