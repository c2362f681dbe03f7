"""Dancer evaluate: the command, the conditions, rollouts, scores, the report, its pictures, tempo following."""
