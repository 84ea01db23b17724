# Kinematic/dynamic model for the controller: Panda + forceps end-effector only (same welds as
# teleop.dmd.yaml). Requires the package map to know uadt_drake_models (models/package.xml).
directives:
- add_model:
    name: panda
    file: package://uadt_drake_models/panda/panda_arm.urdf
- add_weld:
    parent: world
    child: panda::panda_link0
- add_model:
    name: forceps_ee
    file: package://uadt_drake_models/forceps/forceps_ee.sdf
- add_weld:
    parent: panda::panda_link8
    child: forceps_ee::ee_structure
