"""ScaraPlant: the FUM SCARA and the operator's hand as an FMI 3.0 co-simulation FMU in C.

``plant_fmu.build.build_fmu`` compiles the source FMU in ``plant_fmu/ScaraPlant`` into
``build/ScaraPlant.fmu``; ``plant_fmu.plant.ScaraFMU`` instantiates and steps it.
"""
