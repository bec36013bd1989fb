"""The imitation-learning policies, by name, behind one `Policy` interface (see base.py)."""

from .act.configuration_act import PROFILES as ACT_PROFILES
from .act.modeling_act import ACTPolicy
from .base import MODALITIES, Policy, PolicyConfig
from .diffusion.configuration_diffusion import PROFILES as DIFFUSION_PROFILES
from .diffusion.modeling_diffusion import DiffusionPolicy

POLICIES: dict[str, type[Policy]] = {"act": ACTPolicy, "diffusion": DiffusionPolicy}
PROFILES: dict[str, dict[str, PolicyConfig]] = {"act": ACT_PROFILES, "diffusion": DIFFUSION_PROFILES}


def policy_class(name: str) -> type[Policy]:
    try:
        return POLICIES[name]
    except KeyError:
        raise ValueError(f"unknown policy {name!r}; valid policies: {', '.join(POLICIES)}") from None


__all__ = ["MODALITIES", "POLICIES", "PROFILES", "Policy", "PolicyConfig", "policy_class"]
