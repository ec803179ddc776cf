# Built-in scenario bowl-on-plate (stacking); see placeit.engine.scenarios.
description: The YCB bowl on a generated dinner plate (the paper's real-world scenario).
object:
  builtin: bowl
support:
  builtin: plate
