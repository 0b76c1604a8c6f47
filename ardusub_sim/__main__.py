import sys

from ardusub_sim.vehicle import main

sys.exit(main())
