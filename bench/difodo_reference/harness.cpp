// MRPT's CDifodo (Debian libmrpt-vision-dev) fed with a TUM folder's depth PNGs.
//
// usage: difodo_reference FOLDER OUT_TRAJ [downsample=1] [ctf_levels=4] [max_depth=5.0]
//                         [repeat=1]
//
// CDifodo is abstract (loadFrame() is virtual): this harness subclasses it, loads every
// frame into memory first (PNG decoding is not timed), then times loadFrame() +
// odometryCalculation() per frame (wall clock and thread CPU time). MRPT's camera frame is x forward, y left, z up, and
// loadFrame() feeds the image rotated by 180 degrees as MRPT's DifOdometry-Datasets app
// does; the trajectory is written back in the optical frame (x right, y down, z forward),
// T_map_camera starting at identity, TUM format. Prints "frames <n>", "hz <wall-clock rate>"
// and "cpu_hz <rate per CPU second of this thread>".
#include <mrpt/poses/CPose3D.h>
#include <mrpt/vision/CDifodo.h>
#include <png.h>

#include <time.h>

#include <chrono>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <iostream>
#include <sstream>
#include <stdexcept>
#include <string>
#include <vector>

namespace
{
struct DepthImage
{
	double stamp = 0.0;
	int width = 0, height = 0;
	std::vector<uint16_t> data;	 // row-major, raw sensor units
};

DepthImage readPng16(const std::string& path)
{
	FILE* fp = std::fopen(path.c_str(), "rb");
	if (!fp) throw std::runtime_error("cannot open " + path);
	png_structp png = png_create_read_struct(PNG_LIBPNG_VER_STRING, nullptr, nullptr, nullptr);
	png_infop info = png_create_info_struct(png);
	if (setjmp(png_jmpbuf(png)))
	{
		png_destroy_read_struct(&png, &info, nullptr);
		std::fclose(fp);
		throw std::runtime_error("cannot decode " + path);
	}
	png_init_io(png, fp);
	png_read_png(png, info, PNG_TRANSFORM_SWAP_ENDIAN, nullptr);
	DepthImage img;
	img.width = static_cast<int>(png_get_image_width(png, info));
	img.height = static_cast<int>(png_get_image_height(png, info));
	if (png_get_bit_depth(png, info) != 16 || png_get_channels(png, info) != 1)
		throw std::runtime_error(path + ": expected a 16-bit single-channel PNG");
	png_bytepp rows = png_get_rows(png, info);
	img.data.resize(static_cast<size_t>(img.width) * img.height);
	for (int v = 0; v < img.height; v++)
	{
		const auto* row = reinterpret_cast<const uint16_t*>(rows[v]);
		std::copy(row, row + img.width, img.data.begin() + static_cast<size_t>(v) * img.width);
	}
	png_destroy_read_struct(&png, &info, nullptr);
	std::fclose(fp);
	return img;
}

double threadSeconds()
{
	timespec ts{};
	clock_gettime(CLOCK_THREAD_CPUTIME_ID, &ts);
	return ts.tv_sec + 1e-9 * ts.tv_nsec;
}

std::vector<std::string> dataLines(const std::string& path)
{
	std::ifstream f(path);
	if (!f) throw std::runtime_error("cannot open " + path);
	std::vector<std::string> out;
	std::string line;
	while (std::getline(f, line))
		if (!line.empty() && line[0] != '#') out.push_back(line);
	return out;
}

class DifodoHarness : public mrpt::vision::CDifodo
{
   public:
	const DepthImage* current = nullptr;
	float depth_scale = 1000.f;
	float max_depth = 5.f;

	// Sizes and buffers as MRPT's DifOdometry-Datasets app sets them up.
	// The accurate pyramid, as the app uses: MRPT 2.5.8's buildCoordinatesPyramidFast()
	// fails an assertion (linear indexing of its 4x4 mask).
	void configure(int width, int height, float fx, float fy, unsigned ds, unsigned levels)
	{
		fovh = 2.f * std::atan(0.5f * width / fx);
		fovv = 2.f * std::atan(0.5f * height / fy);
		cam_mode = 1;
		downsample = ds;
		fast_pyramid = false;
		m_width = width / ds;
		m_height = height / ds;
		cols = m_width;
		rows = m_height;
		ctf_levels = levels;
		fps = 30.f;
		const unsigned pyr_levels = levels;	 // cols == m_width: no extra levels
		for (auto* v : {&depth, &depth_old, &depth_inter, &depth_warped, &xx, &xx_inter,
						&xx_old, &xx_warped, &yy, &yy_inter, &yy_old, &yy_warped})
			v->resize(pyr_levels);
		transformations.resize(pyr_levels);
		for (unsigned i = 0; i < pyr_levels; i++)
		{
			const unsigned s = 1u << i;
			const unsigned c = m_width / s, r = m_height / s;
			for (auto* v : {&depth, &depth_old, &depth_inter, &depth_warped, &xx, &xx_inter,
							&xx_old, &xx_warped, &yy, &yy_inter, &yy_old, &yy_warped})
			{
				(*v)[i].resize(r, c);
				(*v)[i].fill(0.f);
			}
			transformations[i].resize(4, 4);
		}
		depth_wf.setSize(m_height, m_width);
	}

	void loadFrame() override
	{
		const DepthImage& img = *current;
		const float inv_scale = 1.f / depth_scale;
		for (unsigned j = 0; j < cols; j++)
			for (unsigned i = 0; i < rows; i++)
			{
				const int v = img.height - static_cast<int>(downsample * i) - 1;
				const int u = img.width - static_cast<int>(downsample * j) - 1;
				const float z = img.data[static_cast<size_t>(v) * img.width + u] * inv_scale;
				depth_wf(i, j) = (z < max_depth) ? z : 0.f;
			}
	}

	void firstFrame()
	{
		loadFrame();
		buildCoordinatesPyramid();
	}
};
}  // namespace

int main(int argc, char** argv)
{
	if (argc < 3)
	{
		std::cerr << "usage: " << argv[0]
				  << " FOLDER OUT_TRAJ [downsample] [ctf_levels] [max_depth] [repeat]\n";
		return 2;
	}
	const std::string folder = argv[1];
	const std::string out_path = argv[2];
	const unsigned ds = argc > 3 ? std::stoi(argv[3]) : 1;
	const unsigned levels = argc > 4 ? std::stoi(argv[4]) : 4;
	const float max_depth = argc > 5 ? std::stof(argv[5]) : 5.f;
	const int repeat = argc > 6 ? std::stoi(argv[6]) : 1;

	try
	{
		float fx = 0, fy = 0, cx = 0, cy = 0, scale = 1000.f;
		std::istringstream(dataLines(folder + "/intrinsics.txt").at(0)) >> fx >> fy >> cx >> cy;
		std::istringstream(dataLines(folder + "/scale.txt").at(0)) >> scale;
		std::vector<DepthImage> frames;
		for (const auto& line : dataLines(folder + "/depth.txt"))
		{
			double stamp;
			std::string name;
			std::istringstream(line) >> stamp >> name;
			frames.push_back(readPng16(folder + "/" + name));
			frames.back().stamp = stamp;
		}
		if (frames.size() < 2) throw std::runtime_error("need at least two depth frames");

		// T_optical_mrpt: MRPT x (forward) = optical z, MRPT y (left) = -optical x.
		const mrpt::poses::CPose3D transf(0, 0, 0, 0.5 * M_PI, -0.5 * M_PI, 0);
		const mrpt::math::CMatrixDouble44 T_mrpt_opt = transf.getHomogeneousMatrixVal<mrpt::math::CMatrixDouble44>().inverse();

		double seconds = 0.0, cpu_seconds = 0.0;
		std::vector<mrpt::math::CMatrixDouble44> poses;
		for (int r = 0; r < repeat; r++)
		{
			DifodoHarness odo;
			odo.depth_scale = scale;
			odo.max_depth = max_depth;
			odo.configure(frames[0].width, frames[0].height, fx, fy, ds, levels);
			odo.cam_pose = transf;
			odo.cam_oldpose = transf;
			odo.current = &frames[0];
			odo.firstFrame();
			poses.assign(1, odo.cam_pose.getHomogeneousMatrixVal<mrpt::math::CMatrixDouble44>() * T_mrpt_opt);
			for (size_t k = 1; k < frames.size(); k++)
			{
				odo.current = &frames[k];
				const auto t0 = std::chrono::steady_clock::now();
				const double c0 = threadSeconds();
				odo.loadFrame();
				odo.odometryCalculation();
				cpu_seconds += threadSeconds() - c0;
				seconds += std::chrono::duration<double>(std::chrono::steady_clock::now() - t0)
							   .count();
				poses.push_back(odo.cam_pose.getHomogeneousMatrixVal<mrpt::math::CMatrixDouble44>() * T_mrpt_opt);
			}
		}

		std::ofstream out(out_path);
		out << "# MRPT CDifodo, downsample " << ds << ", ctf_levels " << levels << "\n";
		out << "# timestamp tx ty tz qx qy qz qw\n";
		char buf[256];
		for (size_t k = 0; k < poses.size(); k++)
		{
			const mrpt::poses::CPose3D p(poses[k]);
			mrpt::math::CQuaternionDouble q;
			p.getAsQuaternion(q);
			std::snprintf(
				buf, sizeof(buf), "%.6f %.9f %.9f %.9f %.9f %.9f %.9f %.9f\n", frames[k].stamp,
				p.x(), p.y(), p.z(), q.x(), q.y(), q.z(), q.r());
			out << buf;
		}
		const double n = double(repeat) * double(frames.size() - 1);
		std::printf(
			"frames %zu\nhz %.3f\ncpu_hz %.3f\n", frames.size(), n / seconds, n / cpu_seconds);
	}
	catch (const std::exception& e)
	{
		std::cerr << "difodo_reference: " << e.what() << "\n";
		return 1;
	}
	return 0;
}
