from services.robot_gateway.main import main

main()
