import sys

from softpneu.cli import main

sys.exit(main())
