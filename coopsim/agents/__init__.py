"""Robot agents: the policy interface (:mod:`coopsim.agents.base`) and the topological agent."""

from coopsim.agents.base import POLICIES, Detection, Policy, RobotView, make_policy, register

__all__ = ["POLICIES", "Detection", "Policy", "RobotView", "make_policy", "register"]
