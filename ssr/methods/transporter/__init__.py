"""TransporterNet baseline (Zeng et al. 2020) in PyTorch, trained on the test task's demonstrations.

Modules: augment (SE(2) warps and the sign convention), attention (pick), transport (place),
network (FCN, normalisation, TransporterModel), train (demos -> checkpoint), agent (policy + builder).
"""
from ssr.methods.transporter.agent import TransporterPolicy, build_transporter
from ssr.methods.transporter.network import TransporterModel

__all__ = ["TransporterModel", "TransporterPolicy", "build_transporter"]
