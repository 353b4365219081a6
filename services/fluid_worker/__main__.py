from services.fluid_worker.main import main

main()
