# Built-in scenario stack-bowl (stacking); see placeit.engine.scenarios.
description: YCB bowl stacked on (or in) a second YCB bowl.
object:
  builtin: bowl
support:
  builtin: bowl
