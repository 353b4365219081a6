from services.skill_learning.main import main

main()
