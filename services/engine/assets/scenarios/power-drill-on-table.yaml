# Built-in scenario power-drill-on-table (table-top); see placeit.engine.scenarios.
description: YCB power drill on a 0.6 m square table top.
object:
  builtin: power_drill
support:
  builtin: table
