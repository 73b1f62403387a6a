"""Pieces every layer may import (stdlib only): the domain-error base class."""
