//! HIRO's Ant arenas (tensorflow/models `research/efficient-hrl/environments/maze_env.py` and
//! `maze_env_utils.py`): AntMaze, AntPush and AntFall, generated into the Ant's model at load.
//!
//! A maze is a grid of cells `SCALING` = 8 wide; cell (row i, column j) is centred at
//! (8·j − x_r, 8·i − y_r), where (x_r, y_r) is the robot's cell, so the Ant starts at the origin.
//! A wall cell is a box of the cell's size and height 0.5·8 = 4. A movable cell is a block of
//! the same size on slide joints (Push: x and y, unlimited, mass 0.0002; Fall: y within ±8 and z
//! within [−4, 0], shrunk × 0.99, mass 0.001). A maze with a chasm (−1) is elevated by 4: a
//! platform under every other cell, everything above it raised by 4, the Ant's torso at
//! 0.75 + 4. With movable blocks the contact `solimp` becomes `.995 .995 .01`, else HIRO's
//! ant.xml's `.8 .8 .01`.

use serde::{Deserialize, Serialize};

/// Cell width (`maze_size_scaling`).
pub const SCALING: f64 = 8.0;
/// Block height as a fraction of the cell width (`maze_height`).
pub const HEIGHT: f64 = 0.5;

/// Which of HIRO's arenas.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Maze {
    /// The U-shaped corridor.
    Maze,
    /// A block in the way that must be pushed aside.
    Push,
    /// A chasm to fill by pushing a block into it.
    Fall,
}

/// One cell of a maze's structure.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Cell {
    Free,
    /// Where the robot starts (free).
    Robot,
    Wall,
    /// No platform under it (elevated mazes only).
    Chasm,
    /// A block on slide joints: `Move.XY` (x, y) or `Move.YZ` (y, z).
    MovableXy,
    MovableYz,
}

impl Cell {
    fn movable(self) -> bool {
        matches!(self, Cell::MovableXy | Cell::MovableYz)
    }
}

impl Maze {
    /// `construct_maze(maze_id)`, row i outer (y), column j inner (x).
    pub fn structure(self) -> Vec<Vec<Cell>> {
        use Cell::{Chasm as C, Free as O, MovableXy as Xy, MovableYz as Yz, Robot as R, Wall as W};
        let rows: &[&[Cell]] = match self {
            Maze::Maze => {
                &[&[W, W, W, W, W], &[W, R, O, O, W], &[W, W, W, O, W], &[W, O, O, O, W], &[W, W, W, W, W]]
            }
            Maze::Push => {
                &[&[W, W, W, W, W], &[W, O, R, W, W], &[W, O, Xy, O, W], &[W, W, O, W, W], &[W, W, W, W, W]]
            }
            Maze::Fall => {
                &[&[W, W, W, W], &[W, R, O, W], &[W, O, Yz, W], &[W, C, C, W], &[W, O, O, W], &[W, W, W, W]]
            }
        };
        rows.iter().map(|r| r.to_vec()).collect()
    }

    /// The robot's cell (row, column).
    pub fn robot(self) -> (usize, usize) {
        let s = self.structure();
        (0..s.len())
            .flat_map(|i| (0..s[i].len()).map(move |j| (i, j)))
            .find(|&(i, j)| s[i][j] == Cell::Robot)
            .expect("every maze has a robot cell")
    }

    /// Centre of cell (row, column) in world x-y: the robot's cell is the origin.
    pub fn cell_centre(self, row: usize, col: usize) -> [f64; 2] {
        let (ri, rj) = self.robot();
        [(col as f64 - rj as f64) * SCALING, (row as f64 - ri as f64) * SCALING]
    }

    /// The maze has a chasm, so everything stands on a platform this high (else 0).
    pub fn elevation(self) -> f64 {
        let chasm = self.structure().iter().flatten().any(|&c| c == Cell::Chasm);
        if chasm { HEIGHT * SCALING } else { 0.0 }
    }

    /// The maze has movable blocks (each adds its slide joints to qpos after the Ant's 15).
    pub fn has_blocks(self) -> bool {
        self.structure().iter().flatten().any(|c| c.movable())
    }

    /// The arena's static bodies: one per wall and one per platform ([`static_box`]).
    pub fn static_bodies(self) -> usize {
        let elevated = self.elevation() > 0.0;
        let per_cell = |c: Cell| (c == Cell::Wall) as usize + (elevated && c != Cell::Chasm) as usize;
        self.structure().iter().flatten().map(|&c| per_cell(c)).sum()
    }

    /// Every wall, chasm and movable cell, as (cell, [x0, y0, x1, y1]) in world x-y.
    pub fn rects(self) -> Vec<(Cell, [f64; 4])> {
        let h = SCALING / 2.0;
        let s = self.structure();
        let mut out = Vec::new();
        for (i, row) in s.iter().enumerate() {
            for (j, &c) in row.iter().enumerate() {
                if matches!(c, Cell::Wall | Cell::Chasm) || c.movable() {
                    let [x, y] = self.cell_centre(i, j);
                    out.push((c, [x - h, y - h, x + h, y + h]));
                }
            }
        }
        out
    }

    /// Every movable cell's rect [x0, y0, x1, y1] moved by its slide joints `blocks` (qpos after
    /// the Ant's 15, two per block: x, y for `Move.XY`, y, z for `Move.YZ`).
    pub fn block_rects_at(self, blocks: &[f64]) -> Vec<[f64; 4]> {
        let moved = self.rects().into_iter().filter(|(c, _)| c.movable());
        moved
            .zip(blocks.chunks_exact(2))
            .map(|((c, [x0, y0, x1, y1]), q)| {
                let [dx, dy] = if c == Cell::MovableXy { [q[0], q[1]] } else { [0.0, q[0]] };
                [x0 + dx, y0 + dy, x1 + dx, y1 + dy]
            })
            .collect()
    }

    /// The arena's geoms and bodies, as MuJoCo XML for the `<worldbody>` (`maze_env.py`).
    pub fn worldbody_xml(self) -> String {
        let (s, elev, half) = (self.structure(), self.elevation(), HEIGHT * SCALING / 2.0);
        let cell = SCALING / 2.0;
        let mut xml = String::new();
        for (i, row) in s.iter().enumerate() {
            for (j, &c) in row.iter().enumerate() {
                let [x, y] = self.cell_centre(i, j);
                if elev > 0.0 && c != Cell::Chasm {
                    let size = [cell, cell, half];
                    xml.push_str(&static_box(
                        &format!("elevated_{i}_{j}"),
                        [x, y, half],
                        size,
                        "0.9 0.9 0.9 1",
                    ));
                }
                match c {
                    Cell::Wall => xml.push_str(&static_box(
                        &format!("block_{i}_{j}"),
                        [x, y, elev + half],
                        [cell, cell, half],
                        "0.4 0.4 0.4 1",
                    )),
                    Cell::MovableXy | Cell::MovableYz => xml.push_str(&movable_xml(c, i, j, [x, y], elev)),
                    Cell::Free | Cell::Robot | Cell::Chasm => {}
                }
            }
        }
        xml
    }

    /// Gymnasium's ant.xml (already made rllab's: timestep 0.02, gear 30) made this arena's.
    pub fn edit_ant_xml(self, xml: &str) -> Result<String, String> {
        let edit = |xml: String, from: &str, to: &str| {
            if xml.contains(from) {
                Ok(xml.replacen(from, to, 1))
            } else {
                Err(format!("no `{from}` to edit for the {self:?} arena"))
            }
        };
        let solimp = if self.has_blocks() { ".995 .995 .01" } else { ".8 .8 .01" };
        let mut xml = edit(
            xml.to_string(),
            "<geom conaffinity=\"0\"",
            &format!("<geom solimp=\"{solimp}\" conaffinity=\"0\""),
        )?;
        if self.elevation() > 0.0 {
            let z = 0.75 + self.elevation();
            xml = edit(
                xml,
                r#"<body name="torso" pos="0 0 0.75">"#,
                &format!(r#"<body name="torso" pos="0 0 {z}">"#),
            )?;
        }
        edit(xml, "</worldbody>", &format!("{}</worldbody>", self.worldbody_xml()))
    }
}

/// How far the farthest movable block is from its start: the largest norm of a block's pair of
/// slide joints (`blocks` as [`Maze::block_rects_at`] takes them; 0 without blocks).
pub fn block_shift(blocks: &[f64]) -> f64 {
    blocks.chunks_exact(2).map(|q| q[0].hypot(q[1])).fold(0.0, f64::max)
}

/// A wall or platform: a box at `pos` of half-sizes `size`, as a static body of its own holding
/// one geom of the same name. In the world body, the walls would be one body that each of the
/// Ant's bodies overlaps in MuJoCo's broad phase, and so tested in the mid phase at every
/// physics step; as bodies of their own, the broad phase drops the walls far from the Ant,
/// which takes 10–18% off a step (`goalrl bench envs`) with the same contacts (tested against
/// the boxes put back into the world body, `ant::walls_in_world_body`).
pub(super) fn static_box(name: &str, [x, y, z]: [f64; 3], [sx, sy, sz]: [f64; 3], rgba: &str) -> String {
    format!(
        r#"<body name="{name}" pos="{x} {y} {z}"><geom name="{name}" type="box" size="{sx} {sy} {sz}" contype="1" conaffinity="1" rgba="{rgba}"/></body>"#
    )
}

/// A movable block at cell (i, j): HIRO shrinks falling ones × 0.99 and makes them heavier.
fn movable_xml(c: Cell, i: usize, j: usize, [x, y]: [f64; 2], elev: f64) -> String {
    let falling = c == Cell::MovableYz;
    let half = HEIGHT * SCALING / 2.0;
    let size = SCALING / 2.0 * if falling { 0.99 } else { 1.0 };
    let mass = if falling { "0.001" } else { "0.0002" };
    let limited = if falling { "true" } else { "false" };
    let mut xml = format!(
        r#"<body name="movable_{i}_{j}" pos="{x} {y} {}"><geom name="block_{i}_{j}" type="box" pos="0 0 0" size="{size} {size} {half}" mass="{mass}" contype="1" conaffinity="1" rgba="0.9 0.1 0.1 1"/>"#,
        elev + half
    );
    let slide = |axis: &str, name: &str, limited: &str, range: String| {
        format!(
            r#"<joint name="movable_{name}_{i}_{j}" type="slide" axis="{axis}" armature="0" damping="0.0" limited="{limited}" range="{range}" margin="0.01" pos="0 0 0"/>"#
        )
    };
    if c == Cell::MovableXy {
        xml.push_str(&slide("1 0 0", "x", limited, format!("{} {}", -SCALING, SCALING)));
    }
    xml.push_str(&slide("0 1 0", "y", limited, format!("{} {}", -SCALING, SCALING)));
    if falling {
        xml.push_str(&slide("0 0 1", "z", "true", format!("{} 0", -elev)));
    }
    xml.push_str("</body>");
    xml
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cells_are_centred_on_the_robots_cell() {
        // AntMaze: the robot at row 1, column 1; the U's far end (row 3, column 1) at (0, 16).
        assert_eq!(Maze::Maze.robot(), (1, 1));
        assert_eq!(Maze::Maze.cell_centre(3, 1), [0.0, 16.0]);
        // AntPush: the robot at row 1, column 2; the block right below it, at (0, 8).
        assert_eq!(Maze::Push.robot(), (1, 2));
        assert_eq!(Maze::Push.structure()[2][2], Cell::MovableXy);
        assert_eq!(Maze::Push.cell_centre(2, 2), [0.0, 8.0]);
        // AntFall: the block at (8, 8), the chasm at y = 16, the far side at y = 24.
        assert_eq!(Maze::Fall.cell_centre(2, 2), [8.0, 8.0]);
        assert_eq!(Maze::Fall.structure()[3], [Cell::Wall, Cell::Chasm, Cell::Chasm, Cell::Wall]);
        assert_eq!((Maze::Maze.elevation(), Maze::Push.elevation(), Maze::Fall.elevation()), (0.0, 0.0, 4.0));
        assert!(!Maze::Maze.has_blocks() && Maze::Push.has_blocks() && Maze::Fall.has_blocks());
    }

    #[test]
    fn the_generated_arena_has_every_wall_platform_and_block() {
        let count = |xml: &str, what: &str| xml.matches(what).count();
        let maze = Maze::Maze.worldbody_xml();
        assert_eq!(count(&maze, "<geom name=\"block_"), 18);
        assert_eq!(count(&maze, "<body name=\"block_"), 18, "each wall a static body of its own");
        assert_eq!(count(&maze, "elevated_"), 0);
        let push = Maze::Push.worldbody_xml();
        assert_eq!(count(&push, "<geom name=\"block_"), 19 + 1);
        assert_eq!(count(&push, "type=\"slide\""), 2);
        assert!(push.contains(r#"mass="0.0002""#) && push.contains(r#"limited="false""#));
        let fall = Maze::Fall.worldbody_xml();
        // 24 cells, 2 of them chasm: 22 platforms; 16 walls; one block on y and z slides.
        assert_eq!(count(&fall, "<geom name=\"elevated_"), 22);
        assert_eq!(count(&fall, "<body name=\"elevated_"), 22);
        assert_eq!(count(&fall, "<geom name=\"block_"), 16 + 1);
        assert!(fall.contains(r#"name="movable_z_2_2" type="slide" axis="0 0 1" armature="0" damping="0.0" limited="true" range="-4 0""#));
        assert!(fall.contains(r#"size="3.96 3.96 2""#) && fall.contains(r#"pos="8 8 6""#));
    }

    #[test]
    fn a_blocks_shift_is_the_farthest_any_block_moved() {
        assert_eq!(block_shift(&[]), 0.0);
        // AntFall's block pushed into the chasm: 8 along y, fallen 4.
        assert!((block_shift(&[8.0, -4.0]) - 80f64.sqrt()).abs() < 1e-12);
        assert_eq!(block_shift(&[3.0, 4.0, 0.5, 0.0]), 5.0);
    }
}
