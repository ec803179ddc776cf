# Built-in scenario hanging-mug (hanging); see placeit.engine.scenarios.
description: The YCB mug hung by its handle on a generated mug tree.
object:
  builtin: mug
support:
  builtin: mug_tree
