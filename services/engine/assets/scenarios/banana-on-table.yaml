# Built-in scenario banana-on-table (table-top); see placeit.engine.scenarios.
description: YCB banana dropped on a 0.6 m square table top.
object:
  builtin: banana
support:
  builtin: table
