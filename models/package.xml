<?xml version="1.0"?>
<!-- Package manifest so that package://uadt_drake_models/... URLs resolve in Drake:
       parser.package_map().AddPackageXml("<repo>/models/package.xml") -->
<package format="3">
  <name>uadt_drake_models</name>
  <version>0.1.0</version>
  <description>
    Drake model files for the teleoperated transoral laryngeal microsurgery setup: Franka Panda arm,
    custom forceps end-effector (structure + Maxon motor + forceps, with a separate jaw link),
    laryngoscope and vocal-fold phantom, plus model directives for the simulation and the controller.
  </description>
  <maintainer email="maintainer@example.com">uadt_drake maintainers</maintainer>
  <license>BSD-3-Clause</license>
  <export/>
</package>
