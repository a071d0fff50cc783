import sys

from ibs_force.cli.main import main

sys.exit(main())
