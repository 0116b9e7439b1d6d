<!-- The face rig in a scene: light, backdrop and a camera on the face (the one sim.render uses). -->
<mujoco model="nsa_face_rig_scene">
  <include file="face_rig.xml"/>

  <statistic center="0.07 0 0.34" extent="0.3"/>

  <visual>
    <headlight diffuse="0.5 0.5 0.5" ambient="0.3 0.3 0.3" specular="0 0 0"/>
    <global azimuth="180" elevation="-10" offwidth="1280" offheight="960"/>
    <quality shadowsize="2048"/>
  </visual>

  <asset>
    <texture name="backdrop" type="skybox" builtin="gradient" rgb1="0.35 0.40 0.48" rgb2="0.08 0.09 0.12"
             width="256" height="256"/>
  </asset>

  <worldbody>
    <light name="key" pos="0.6 0.3 0.9" dir="-0.6 -0.3 -0.55" directional="true" diffuse="0.7 0.7 0.7"/>
    <!-- Looks back along -x at the face; image right is the performer's left (+y). -->
    <camera name="face" pos="0.50 0 0.335" xyaxes="0 1 0 0 0 1" fovy="30"/>
    <camera name="three_quarter" pos="0.40 0.28 0.38" xyaxes="-0.57 0.82 0 -0.08 -0.06 0.99" fovy="35"/>
  </worldbody>
</mujoco>
