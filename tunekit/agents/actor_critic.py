"""Former home of the off-policy base, now ``tunekit.agents.off_policy``; kept for plugins that import
``ActorCritic`` from here, deprecated."""

from tunekit.agents.off_policy import OffPolicyAgent, OffPolicyParams

ActorCritic = OffPolicyAgent

__all__ = ["ActorCritic", "OffPolicyAgent", "OffPolicyParams"]
