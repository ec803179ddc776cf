# Built-in scenario screwdriver-on-support (insertion); see placeit.engine.scenarios.
# The generated object's mass is our choice, typical of a real screwdriver.
description: A generated screwdriver stored tip-down in a rack with three holes.
object:
  builtin: screwdriver
  mass: 0.09
support:
  builtin: screwdriver_support
