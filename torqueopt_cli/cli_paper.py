"""Placeholder: commands added in their own issue."""
