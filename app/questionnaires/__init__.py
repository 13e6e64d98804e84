"""Questionnaires of choices between two planned paths, kept in the database (issue 21, part 3)."""
