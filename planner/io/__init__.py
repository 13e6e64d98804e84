"""The planner's ways in and out besides JSON: CommonRoad files and matplotlib figures."""
