# Built-in scenario peg-in-hole (insertion); see placeit.engine.scenarios.
# The generated object's mass is our choice, typical of a real steel peg.
description: A 25 mm steel-like peg into a blind hole with 1.5 mm radial clearance.
object:
  builtin: peg
  mass: 0.08
support:
  builtin: hole_block
