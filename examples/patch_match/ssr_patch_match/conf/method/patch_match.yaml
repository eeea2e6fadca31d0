# The same method found through a config folder instead of the entry point:
#   python -m ssr.sweep method=patch_match 'hydra.searchpath=[pkg://ssr_patch_match.conf]' ...
# (or file://<this conf folder>). _target_ names the builder; options are its dataclass's keys.
name: patch_match
_target_: ssr_patch_match.method.build
options:
  patch_px: 9
  demo: 0
