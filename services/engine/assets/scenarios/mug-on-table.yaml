# Built-in scenario mug-on-table (table-top); see placeit.engine.scenarios.
description: YCB mug on a 0.6 m square table top.
object:
  builtin: mug
support:
  builtin: table
