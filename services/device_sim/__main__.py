from services.device_sim.main import main

main()
