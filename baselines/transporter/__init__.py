"""The old home of the TransporterNet baseline, kept so ``python -m baselines.transporter.train`` works.
The code is ``ssr.methods.transporter``."""
