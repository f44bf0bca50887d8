"""Every setting in one home.

:mod:`.spec` says how a setting is declared (type, default, range, meaning) beside its
dataclass field; :mod:`.parameters` is the node's parameter set built from those declarations,
with the rules to read a parameter YAML, used alike by the node, the bag tools and the CLI.
"""
