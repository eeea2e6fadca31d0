"""``python -m baselines.transporter.train fold=<task> ...``: TransporterNet training (``ssr.methods.transporter.train``)."""
from ssr.methods.transporter.train import cli

if __name__ == "__main__":
    cli()
