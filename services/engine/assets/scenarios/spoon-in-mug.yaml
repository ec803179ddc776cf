# Built-in scenario spoon-in-mug (insertion); see placeit.engine.scenarios.
# The generated object's mass is our choice, typical of a real steel spoon.
description: A generated spoon put into the YCB mug.
object:
  builtin: spoon
  mass: 0.035
support:
  builtin: mug
