"""Jinja2 C templates for annfw firmware blocks (package data)."""

from pathlib import Path

TEMPLATE_DIR = Path(__file__).resolve().parent
