"""PH-Dreamer's physics modules, pure torch, independent of the agent (docs/methods/ph_dreamer.md).

- `ph_rssm`: the implicit branch, a port-Hamiltonian shadow transition on `h^phys` (card §1);
- `energy_model`: the explicit branch, a kinematics-aware energy model on `qpos` (card §2-§3);
- `constraints`: the stage-2 energy/smoothness constraints and their dual ascent (card §4);
- `integrators`: the RK4 step both branches share.
"""

from phbench.ph.constraints import DualAscent, energy_constraints
from phbench.ph.energy_model import EnergyModel, JointSpec
from phbench.ph.integrators import rk4_step
from phbench.ph.ph_rssm import PHField, ShadowTransition, scale_action

__all__ = [
    "DualAscent",
    "EnergyModel",
    "JointSpec",
    "PHField",
    "ShadowTransition",
    "energy_constraints",
    "rk4_step",
    "scale_action",
]
