"""Moved to :mod:`softpneu.twin_sensitivity` (it needs the science only); this name keeps working."""

from softpneu.twin_sensitivity import CHOICES, Choice, main, sensitivity, tornado_png

__all__ = ["Choice", "CHOICES", "sensitivity", "tornado_png", "main"]

if __name__ == "__main__":
    main()
