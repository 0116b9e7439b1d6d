<!-- The face rig in a scene: a three-point light (no shadows), a backdrop and the cameras (`face` is the one
     sim.render uses: head and shoulders, slightly from the performer's left and above). -->
<mujoco model="nsa_face_rig_scene">
  <include file="face_rig.xml"/>

  <statistic center="0.07 0 0.34" extent="0.3"/>

  <visual>
    <headlight diffuse="0.25 0.25 0.25" ambient="0.22 0.22 0.24" specular="0 0 0"/>
    <global azimuth="180" elevation="-10" offwidth="1280" offheight="1024"/>
    <!-- No multisampling or shadow maps: on software GL they cost 2x and 2.4x per frame
         (bench/bench_sim.py), and a shadowless key light reads the face as well. -->
    <quality offsamples="0"/>
  </visual>

  <asset>
    <texture name="backdrop" type="skybox" builtin="gradient" rgb1="0.34 0.38 0.45" rgb2="0.07 0.08 0.10"
             width="256" height="256"/>
  </asset>

  <worldbody>
    <light name="key" pos="0.55 0.35 0.75" dir="-0.55 -0.35 -0.42" directional="true" diffuse="0.62 0.60 0.57"
           specular="0.25 0.25 0.25" castshadow="false"/>
    <light name="fill" pos="0.5 -0.5 0.4" dir="-0.5 0.5 -0.05" directional="true" diffuse="0.22 0.23 0.26"
           specular="0 0 0" castshadow="false"/>
    <light name="rim" pos="-0.5 0.0 0.7" dir="0.5 0 -0.35" directional="true" diffuse="0.28 0.28 0.30"
           specular="0.1 0.1 0.1" castshadow="false"/>
    <!-- Looks back along -x at the face; image right is the performer's left (+y). -->
    <camera name="face" mode="fixed" pos="0.62 0.10 0.37" xyaxes="-0.16 0.987 0 -0.05 -0.008 0.999" fovy="30"/>
    <camera name="front" pos="0.62 0 0.34" xyaxes="0 1 0 0 0 1" fovy="30"/>
    <camera name="three_quarter" pos="0.40 0.28 0.38" xyaxes="-0.57 0.82 0 -0.08 -0.06 0.99" fovy="35"/>
  </worldbody>
</mujoco>
