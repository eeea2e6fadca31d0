# Not a method: `method=all` asks the sweeper (ssr/harness/sweeper.py) for one job per method of the
# registry (ssr/methods/__init__.py) that has a conf/method/<name>.yaml. `--cfg job method=all` shows it unexpanded.
name: all
options: {}
