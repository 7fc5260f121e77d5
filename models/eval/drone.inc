// The evaluation set's drone for POV-Ray 3.7 (issue 21): a quadrotor with a body, four arms and
// motors, blurred propellers, two legs with skids, red and green navigation lights, and under it
// the LED ring: N beads of 5 mm on a circle of diameter 0.3 m, on a dark hoop.
//
// Body frame: POV-Ray's, y up, x to the drone's right, z forward; metres. The ring's circle (the
// beads' centres, the one the labels project) is centred on (0, RING_Y, 0) in the plane y = RING_Y
// with radius RING_R. `make_set.py` places the drone in the camera's frame with a matrix and
// writes the truth from the same numbers.

#declare RING_R = 0.15;
#declare RING_Y = -0.076;
#declare BEAD_R = 0.0025;

#declare Plastic = texture {
  pigment { rgb <0.05, 0.05, 0.055> }
  finish { ambient 0.25 diffuse 0.6 specular 0.3 roughness 0.02 }
}
#declare Grey = texture {
  pigment { rgb <0.35, 0.36, 0.38> }
  finish { ambient 0.25 diffuse 0.7 specular 0.2 roughness 0.05 }
}

// Ring: 0 none, 1 unlit (white beads, no light), 2 lit. LedCol the LEDs' colour, LedL their
// radiance (linear, 1 = a white surface at the exposure), Phase the first bead's angle (degrees).
// NavL the navigation lights' radiance (0: off).
#macro Drone(Ring, N, LedCol, LedL, Phase, NavL)
union {
  // Body and canopy.
  superellipsoid { <0.35, 0.35> scale <0.085, 0.032, 0.11> texture { Plastic } }
  sphere { 0, 1 scale <0.06, 0.03, 0.07> translate <0, 0.03, 0.01> texture { Grey } }
  // Battery under the body, inside the ring.
  box { <-0.04, -0.07, -0.07>, <0.04, -0.03, 0.07> texture { Grey } }
  // Arms, motors and blurred propellers on the diagonals.
  #local K = 0;
  #while (K < 4)
    #local A = radians(45 + 90 * K);
    #local Tip = <0.23 * sin(A), 0.0, 0.23 * cos(A)>;
    cylinder { <0, 0, 0>, Tip, 0.011 texture { Plastic } }
    cylinder { Tip - <0, 0.012, 0>, Tip + <0, 0.028, 0>, 0.019 texture { Grey } }
    cylinder { Tip + <0, 0.03, 0>, Tip + <0, 0.033, 0>, 0.12
      pigment { rgbt <0.15, 0.15, 0.15, 0.8> } finish { ambient 0.2 diffuse 0.5 } }
    #local K = K + 1;
  #end
  // Legs (two pairs, splayed) and skids, outside the battery, below the ring.
  #local S = -1;
  #while (S <= 1)
    cylinder { <0.05 * S, -0.03, 0.06>, <0.12 * S, -0.21, 0.08>, 0.006 texture { Plastic } }
    cylinder { <0.05 * S, -0.03, -0.06>, <0.12 * S, -0.21, -0.08>, 0.006 texture { Plastic } }
    cylinder { <0.12 * S, -0.21, -0.17>, <0.12 * S, -0.21, 0.17>, 0.007 texture { Plastic } }
    #local S = S + 2;
  #end
  // The hoop that carries the beads, and the beads just below and outside it.
  #if (Ring > 0)
    torus { RING_R - 0.004, 0.004 translate <0, RING_Y + 0.004, 0> texture { Plastic } }
    cylinder { <0, -0.03, 0>, <0, RING_Y + 0.004, 0>, 0.005 texture { Plastic } }
    #local K = 0;
    #while (K < N)
      #local A = radians(Phase + 360 * K / N);
      sphere { <RING_R * cos(A), RING_Y, RING_R * sin(A)>, BEAD_R
        #if (Ring = 2)
          pigment { rgb LedCol } finish { emission LedL ambient 0 diffuse 0.2 }
        #else
          pigment { rgb <0.85, 0.85, 0.8> } finish { ambient 0.3 diffuse 0.8 specular 0.6 roughness 0.01 }
        #end
      }
      #local K = K + 1;
    #end
  #end
  // Navigation lights at the front motors: red on the left (-x), green on the right.
  #if (NavL > 0)
    #local A = radians(45);
    sphere { <0.23 * sin(A), -0.016, 0.23 * cos(A)>, 0.004
      pigment { rgb <0.1, 1.0, 0.25> } finish { emission NavL ambient 0 diffuse 0 } }
    sphere { <-0.23 * sin(A), -0.016, 0.23 * cos(A)>, 0.004
      pigment { rgb <1.0, 0.08, 0.05> } finish { emission NavL ambient 0 diffuse 0 } }
  #end
}
#end

// A photograph far behind, facing the camera: the image's unit square scaled to W × H metres,
// its lower-left corner at (X0, Y0), at depth Z; Gain its radiance (it is lit by nothing else).
// Png: 1 for a PNG file, 0 for a JPEG.
#macro Backdrop(File, Png, W, H, X0, Y0, Z, Gain)
polygon { 5, <0, 0>, <1, 0>, <1, 1>, <0, 1>, <0, 0>
  texture {
    pigment { image_map { #if (Png) png #else jpeg #end File once interpolate 2 } }
    finish { emission Gain ambient 0 diffuse 0 }
  }
  scale <W, H, 1> translate <X0, Y0, Z>
}
#end
