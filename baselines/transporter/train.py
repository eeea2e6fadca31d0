"""``python -m baselines.transporter.train fold=<task|all> ...``: TransporterNet training
(``ssr.train_transporter``)."""
if __name__ == "__main__":
    from ssr.train_transporter import cli

    cli()
