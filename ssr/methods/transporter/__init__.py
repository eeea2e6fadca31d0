"""TransporterNet baseline (Zeng et al. 2020) in PyTorch, trained on the test task's demonstrations.

Modules: augment (SE(2) warps and the sign convention), attention (pick), transport (place),
network (FCN, normalisation, TransporterModel), train (demos -> checkpoint), agent (policy + builder),
layout (where runs and checkpoints live). Importing the package itself loads nothing, so the
torch-free ``layout`` can be imported without torch.
"""
